"""Stacking onto a tower with real physics: nesting, piling, the rim that catches, the tumble that is undone."""

import numpy as np
import pytest

from roar.sim import tower, world
from roar.sim.actions import pose
from roar.sim.objects import BY_NAME


def build(names: list[str], seed: int = 0) -> list[tower.TowerStep]:
    cid = world.client()
    state = tower.start(cid, BY_NAME[names[0]])
    steps = []
    for k, name in enumerate(names[1:]):
        step = tower.stack_onto(cid, state, BY_NAME[name], np.random.default_rng(seed + k))
        steps.append(step)
        state = step.tower
    return steps


def test_cups_nested_from_the_largest_and_a_ball_last_keep_the_height_of_the_largest():
    """The seed's Fig. 6: hollow objects inserted into each other, the ball at the end: one level high."""
    steps = build(["cup-xl", "cup-large", "cup-medium", "ball-small"])
    assert [(s.onto, s.effect) for s in steps] == [
        ("cup-xl", "inserted-in"),
        ("cup-large", "inserted-in"),
        ("cup-medium", "inserted-in"),
    ]
    assert steps[-1].tower.names == ["cup-xl", "cup-large", "cup-medium", "ball-small"]
    assert steps[-1].tower.height == pytest.approx(BY_NAME["cup-xl"].height, abs=0.005)


def test_a_box_on_a_box_piles_up_and_the_tower_grows_by_its_height():
    [step] = build(["box-large", "box-small"])
    assert (step.onto, step.effect) == ("box-large", "piled-up")
    assert step.tower.height == pytest.approx(BY_NAME["box-large"].height + BY_NAME["box-small"].height, abs=0.005)
    assert step.interaction().pair == ("box-large", "box-small")


def test_a_box_released_over_a_ball_in_a_cup_piles_up_on_the_cups_rim():
    """Perceived against what it rests on (the cup), not against the ball added last: a lone ball would tumble it."""
    steps = build(["cup-large", "ball-small", "box-large"])
    assert [(s.onto, s.effect) for s in steps] == [("cup-large", "inserted-in"), ("cup-large", "piled-up")]
    assert steps[-1].tower.top == "box-large"


def test_a_release_that_tumbles_is_undone():
    cid = world.client()
    state = tower.start(cid, BY_NAME["lying-cylinder-large"])
    step = tower.stack_onto(cid, state, BY_NAME["box-small"], np.random.default_rng(0))
    assert (step.onto, step.effect) == ("lying-cylinder-large", "tumbled-over")
    assert step.tower == state
    assert step.details["objects_below"] == 1.0


def test_a_tower_rebuilt_in_a_fresh_world_stays_where_it_rested():
    state = build(["box-large", "cup-large", "ball-small"])[-1].tower
    cid = world.client()
    _, bodies = tower.rebuild(cid, state)
    before = [pose(cid, body)[0] for _, body in bodies]
    world.step(cid, 240)
    assert max(np.linalg.norm(pose(cid, body)[0] - b) for (_, body), b in zip(bodies, before, strict=True)) < 1e-3


def test_the_same_random_stream_gives_the_same_step():
    state = build(["box-large", "cup-large"])[-1].tower
    cid = world.client()
    first = tower.stack_onto(cid, state, BY_NAME["box-xl"], np.random.default_rng(5))
    again = tower.stack_onto(cid, state, BY_NAME["box-xl"], np.random.default_rng(5))
    assert first == again


def test_an_object_already_in_the_tower_cannot_be_released_again():
    state = tower.start(world.client(), BY_NAME["box-large"])
    with pytest.raises(ValueError, match="box-large is already in the tower"):
        tower.stack_onto(world.client(), state, BY_NAME["box-large"], np.random.default_rng(0))


@pytest.mark.parametrize(
    ("perceived", "expected"),
    [
        ([("ball", "piled-up"), ("cup", "inserted-in")], ("cup", "inserted-in")),  # inside the cup, on the ball
        ([("ball", "tumbled-over"), ("cup", "piled-up")], ("cup", "piled-up")),  # caught by the rim
        ([("inner", "inserted-in"), ("outer", "inserted-in")], ("inner", "inserted-in")),  # the innermost
        ([("box", "covered"), ("base", "piled-up")], ("box", "covered")),
        ([("ball", "tumbled-over"), ("cup", "tumbled-over")], ("ball", "tumbled-over")),
    ],
)
def test_the_object_interacted_with(perceived, expected):
    assert tower.interacted(perceived, top=perceived[0][0]) == expected


def test_the_top_taken_off_leaves_the_rest_standing():
    """Issue 27's unstack: the box lifted off the box; the lower box stays where it rested."""
    [step] = build(["box-large", "box-small"])
    cid = world.client()
    removal = tower.unstack(cid, step.tower)
    assert (removal.removed, removal.effect) == ("box-small", "lifted-off")
    assert removal.tower is not None and removal.tower.names == ["box-large"]
    assert removal.tower.height == pytest.approx(BY_NAME["box-large"].height, abs=0.005)
    assert removal.details["rest_travel"] < 0.01
    last = tower.unstack(cid, removal.tower)
    assert (last.removed, last.effect, last.tower) == ("box-large", "lifted-off", None)
