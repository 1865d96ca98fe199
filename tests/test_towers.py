"""The tower monitor in the real simulator, on the memory ports (no database): the seed's Fig. 6 and a deviation."""

from __future__ import annotations

import pytest

from roar.planning.adapters.memory import MemoryEffects, MemoryWriteBack, NoWait
from roar.planning.ports import EffectAnswer
from roar.planning.tower_monitor import build_tower, knowledge_planner
from roar.planning.towers import tower_domain
from roar.sim import dataset
from roar.sim.objects import BY_NAME
from roar.towers import SimTowerWorld

CUPS_AND_BALL = ["cup-xl", "cup-large", "cup-medium", "ball-small"]


def pair_trials(names: list[str]) -> dict[tuple[str, str], str]:
    return {t.pair: t.effect for t in dataset.simulate(dataset.plan_tasks([BY_NAME[n] for n in names], ["stack"]))}


def test_cups_and_a_ball_planned_on_pair_trials_are_built_one_level_high():
    """Every pair tried first (the oracle): the plan of Fig. 6 holds in the tower, step by step."""
    effects = MemoryEffects({p: EffectAnswer(e, 1.0, "observed") for p, e in pair_trials(CUPS_AND_BALL).items()})
    world = SimTowerWorld(seed=0)
    run = build_tower(CUPS_AND_BALL[::-1], knowledge_planner(tower_domain(), effects, 0.5), world, MemoryWriteBack(),
                      NoWait())  # fmt: skip
    assert run.complete and run.replans == 0 and not any(s.deviated for s in run.steps)
    assert run.stack.objects == tuple(CUPS_AND_BALL) and run.stack.levels == 1
    assert run.height == pytest.approx(BY_NAME["cup-xl"].height, abs=0.005)
    assert world.picture().shape == (300, 360, 3)


def test_a_wrong_prediction_deviates_is_learned_and_the_rest_is_re_planned():
    truth = pair_trials(["box-large", "box-small", "ball-small"])
    answers = {p: EffectAnswer(e, 0.8, "predicted") for p, e in truth.items()}
    answers[("box-large", "box-small")] = EffectAnswer("inserted-in", 0.9, "predicted")  # a box holds nothing
    effects = MemoryEffects(answers)
    write_back = MemoryWriteBack(effects)
    run = build_tower(["ball-small", "box-small", "box-large"], knowledge_planner(tower_domain(), effects, 0.5),
                      SimTowerWorld(seed=0), write_back, NoWait())  # fmt: skip
    [deviation] = [s for s in run.steps if s.deviated]
    assert (deviation.expected, deviation.observed, deviation.onto) == ("inserted-in", "piled-up", "box-large")
    assert effects.answers[("box-large", "box-small")] == EffectAnswer("piled-up", 1.0, "observed")
    assert run.replans == 1 and run.complete and run.stack.levels == 3
    assert len(write_back.recorded) == 3 and write_back.recorded[1].rows[0]["objects_below"] == 1.0


def test_the_world_refuses_steps_out_of_order():
    world = SimTowerWorld()
    with pytest.raises(ValueError, match="place an object first"):
        world.release("box-small")
    world.place("box-large")
    with pytest.raises(ValueError, match="the tower is started already"):
        world.place("box-small")


def test_a_step_that_raises_the_tower_is_taken_off_again_written_back_and_re_planned():
    """Issue 27: recovery. The box piles up where an insertion was planned (two levels, not one): the monitor
    lifts it off (unstack, in pybullet), writes the removal back like any step, and re-plans with it free."""
    truth = pair_trials(["box-large", "box-small", "ball-small"])
    answers = {p: EffectAnswer(e, 0.8, "predicted") for p, e in truth.items()}
    answers[("box-large", "box-small")] = EffectAnswer("inserted-in", 0.9, "predicted")  # a box holds nothing
    effects = MemoryEffects(answers)
    write_back = MemoryWriteBack(effects)
    world = SimTowerWorld(seed=0)
    run = build_tower(["ball-small", "box-small", "box-large"], knowledge_planner(tower_domain(), effects, 0.5),
                      world, write_back, NoWait(), recover=True)  # fmt: skip
    [removal] = [s for s in run.steps if s.removal]
    deviation = run.steps[removal.number - 2]
    assert (deviation.expected, deviation.observed, deviation.levels) == ("inserted-in", "piled-up", 2)
    assert str(removal.planned.step) == "unstack(box-large,box-small,h2,h1)"
    assert (removal.expected, removal.observed, removal.onto, removal.levels) == ("lifted-off", "lifted-off",
                                                                                 "box-large", 1)  # fmt: skip
    assert removal.details["objects_left"] == 1.0
    logged = write_back.recorded[removal.number - 1]
    assert (logged.action, logged.observed, logged.table) == (str(removal.planned.step), "lifted-off", "tower_context")
    assert logged.rows[0]["action"] == "unstack" and logged.rows[0]["other_object"] == "box-small"
    assert run.complete and run.replans == 1 and run.removals == 1
    assert run.stack.objects == ("box-large", "box-small", "ball-small")
    assert world.tower is not None and world.tower.names == list(run.stack.objects)
