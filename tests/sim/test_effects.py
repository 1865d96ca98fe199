"""The effect categories' thresholds, on hand-made measurements (no physics)."""

from roar.sim.effects import EFFECTS, Box2, SingleMotion, StackOutcome, classify_single, classify_stack


def motion(**overrides) -> SingleMotion:
    values = {"travel": 0.0, "dz": 0.0, "tilt": 0.0, "turn": 0.0, "finger_progress": 1.0, "visible": True}
    return SingleMotion(**{**values, **overrides})


def test_single_object_categories():
    assert classify_single(motion(tilt=80.0, travel=0.05, turn=1.5)) == "toppled"
    assert classify_single(motion(travel=0.05, turn=3.0)) == "rolled"
    assert classify_single(motion(travel=0.05, turn=0.1)) == "pushed"
    assert classify_single(motion(travel=0.002, finger_progress=0.3)) == "resisted"
    assert classify_single(motion(travel=0.002, finger_progress=1.0)) == "nothing"


def test_single_object_thresholds_are_boundaries():
    assert classify_single(motion(tilt=44.9, travel=0.05)) == "pushed"
    assert classify_single(motion(tilt=45.0, travel=0.05)) == "toppled"
    assert classify_single(motion(travel=0.0099, finger_progress=1.0)) == "nothing"
    assert classify_single(motion(travel=0.01, turn=0.99)) == "pushed"
    assert classify_single(motion(travel=0.01, turn=1.0)) == "rolled"


BIG = Box2(-0.05, -0.05, 0.05, 0.05, 0.0, 0.10)
SMALL_INSIDE = Box2(-0.02, -0.02, 0.02, 0.02, 0.006, 0.046)
SMALL_ON_TOP = Box2(-0.02, -0.02, 0.02, 0.02, 0.10, 0.14)


def outcome(above, below, **overrides) -> StackOutcome:
    values = {
        "below_travel": 0.0,
        "touching": True,
        "above_on_table": False,
        "above_tilt": 0.0,
        "above_opens_down": False,
        "below_opens_up": False,
    }
    return StackOutcome(above=above, below=below, **{**values, **overrides})


def test_stack_categories():
    assert classify_stack(outcome(SMALL_ON_TOP, BIG)) == "piled-up"
    assert classify_stack(outcome(SMALL_INSIDE, BIG, below_opens_up=True)) == "inserted-in"
    covering = Box2(-0.05, -0.05, 0.05, 0.05, 0.0, 0.10)
    assert classify_stack(outcome(covering, SMALL_INSIDE, above_opens_down=True, above_on_table=True)) == "covered"
    fallen = Box2(0.10, 0.10, 0.14, 0.14, 0.0, 0.04)
    assert classify_stack(outcome(fallen, BIG, touching=False, above_on_table=True)) == "tumbled-over"


def test_a_knocked_over_stack_tumbled_even_if_it_looks_piled():
    assert classify_stack(outcome(SMALL_ON_TOP, BIG, below_travel=0.05)) == "tumbled-over"


def test_containment_needs_an_opening():
    """A solid object cannot hold anything: overlapping boxes from a slide-off are not 'inserted-in'."""
    assert classify_stack(outcome(SMALL_INSIDE, BIG, below_opens_up=False)) == "tumbled-over"


def test_a_tilted_object_does_not_pile_up():
    assert classify_stack(outcome(SMALL_ON_TOP, BIG, above_tilt=40.0)) == "tumbled-over"


def test_the_single_object_classifier_answers_exactly_the_declared_categories():
    motions = [
        SingleMotion(travel, 0.0, tilt, turn, progress, True)
        for travel in (0.0, 0.05)
        for tilt in (0.0, 60.0)
        for turn in (0.0, 2.0)
        for progress in (0.5, 1.0)
    ]
    assert {classify_single(m) for m in motions} == set(EFFECTS["push"])
