"""Physics sanity: the effects a person expects, over several sizes each, from real pybullet runs."""

import numpy as np
import pytest

from roar.sim import actions, world
from roar.sim.objects import BY_NAME, LIBRARY


def effect(action: str, name: str, other: str | None = None, seed: int = 0) -> str:
    rng = np.random.default_rng(seed)
    other_obj = BY_NAME[other] if other else None
    return actions.perform(world.client(), action, BY_NAME[name], other_obj, rng).effect


def names(shape: str) -> list[str]:
    return [o.name for o in LIBRARY if o.shape == shape]


@pytest.mark.parametrize("name", ["lying-cylinder-small", "lying-cylinder-large", "lying-cylinder-fat"])
def test_a_lying_cylinder_poked_across_its_axis_rolls(name):
    assert effect("front-poke", name) == "rolled"
    assert effect("side-poke", name) == "pushed"  # along its axis it slides


@pytest.mark.parametrize("name", ["box-xs", "box-medium", "flat-box-small", "plate-small"])
def test_a_box_is_pushed(name):
    assert effect("push", name) == "pushed"
    assert effect("front-poke", name) == "pushed"


@pytest.mark.parametrize("name", ["tall-block-small", "tall-block-large", "tall-block-xxl"])
def test_a_tall_thin_block_poked_high_topples(name):
    assert effect("front-poke", name) == "toppled"


@pytest.mark.parametrize("name", ["tube-small", "tube-large", "tube-wide"])
def test_the_finger_goes_through_a_tube_on_top_poke(name):
    assert effect("top-poke", name) == "nothing"


@pytest.mark.parametrize("name", ["box-heavy-large", "box-heavy-xl", "cylinder-heavy"])
def test_a_large_heavy_object_resists(name):
    assert effect("top-poke", name) == "resisted"
    assert effect("front-poke", name) == "resisted"  # too heavy for the finger's force limit


@pytest.mark.parametrize(
    ("small", "container"),
    [("box-xs", "cup-large"), ("ball-small", "cup-xl"), ("box-xs", "tube-large"), ("cylinder-xs", "tube-wide")],
)
def test_a_small_object_released_over_a_larger_open_cup_or_tube_is_inserted(small, container):
    assert effect("stack", small, container) == "inserted-in"


@pytest.mark.parametrize(
    ("cover", "small"),
    [("inverted-cup-large", "box-xs"), ("inverted-cup-xl", "ball-small"), ("inverted-cup-wide", "cylinder-xs")],
)
def test_an_inverted_cup_released_over_a_smaller_object_covers_it(cover, small):
    assert effect("stack", cover, small) == "covered"


@pytest.mark.parametrize("above", ["box-small", "cup-small", "plate-small", "cylinder-medium"])
@pytest.mark.parametrize("below", ["ball-large", "ball-xxl", "lying-cylinder-large", "lying-cylinder-fat"])
def test_anything_released_onto_a_sphere_or_lying_cylinder_tumbles(above, below):
    assert effect("stack", above, below) == "tumbled-over"


@pytest.mark.parametrize(
    ("small", "large"), [("box-xs", "box-large"), ("box-small", "box-xl"), ("flat-box-xs", "box-medium")]
)
def test_a_box_on_a_larger_box_piles_up(small, large):
    assert effect("stack", small, large) == "piled-up"


def test_every_object_rests_where_it_is_placed():
    cid = world.client()
    for obj in LIBRARY:
        world.reset(cid)
        body = world.spawn(cid, obj)
        world.step(cid, 60)
        position, _ = world.pb.getBasePositionAndOrientation(body, physicsClientId=cid)
        assert abs(position[2] - obj.height / 2) < 0.003, obj.name
        assert np.hypot(position[0], position[1]) < 0.003, obj.name


def test_the_simulator_prints_no_third_party_banner():
    """pybullet announces its build time on import, in every process; ROAR's output must not carry it."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", "import roar.sim.dataset"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stdout == "" and "pybullet" not in done.stderr
