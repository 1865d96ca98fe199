"""From continuous effect to the seed's discrete effect categories, with every threshold in one place.

Poke and push (one object): ``toppled`` when the object's support changed
(tilt ≥ TOPPLE_TILT), ``rolled`` when it travelled and turned about a
horizontal axis (rolling, not sliding), ``pushed`` when it travelled without
either, ``resisted`` when it stayed and the finger was stopped short of its
path, ``nothing`` when it stayed and the finger went on freely (e.g. through a
tube's hole or into a cup).

Stack (object A released above object B), following the seed's definitions
("covered: the top object is a cup that covers and completely contains the
lower object"; "inserted in: the lower object is the container and the top
object drops into it"): ``covered`` when A is open at the bottom and came down
level around B (B's footprint inside A's, A's rim below B's top),
``inserted-in`` when A came down inside B (A's footprint inside B's, or A's
centre over B and A's bottom below B's top without touching the table),
``piled-up`` when A rests level on B, ``tumbled-over`` otherwise (A fell off,
lies tilted against B, or B was knocked away).

Unstack (the top object of a tower lifted straight off): ``lifted-off`` when
the rest of the tower stayed (no object travelled ``B_KNOCKED`` or tilted
``TOPPLE_TILT``), ``disturbed`` otherwise. It is not a trial of its own (it
needs a tower), so it is not among :data:`ACTIONS`.
"""

from __future__ import annotations

from dataclasses import dataclass

MOVED = 0.01  # m: an object whose centre travelled less than this stayed where it was
TOPPLE_TILT = 45.0  # degrees: support axis turned at least this much → toppled
ROLL_TURN = 1.0  # rad: turned at least this much about horizontal axes while travelling → rolled
FINGER_BLOCKED = 0.8  # finger covered less than this fraction of its path → it was stopped
SINK = 0.01  # m: A's bottom this far below B's top counts as "down inside / around"
FOOTPRINT_SLACK = 0.005  # m: tolerance on footprint containment
B_KNOCKED = 0.03  # m: the lower object moving this far means the stack fell apart
LEVEL_TILT = 30.0  # degrees: a covering or piled-up object sits (nearly) level
ON_TABLE = 0.004  # m: an object whose bottom is this close to the table top touches it

SINGLE_ACTIONS = ("front-poke", "side-poke", "top-poke", "push")
ACTIONS = (*SINGLE_ACTIONS, "stack")
SINGLE_EFFECTS = ("pushed", "rolled", "toppled", "resisted", "nothing")
STACK_EFFECTS = ("piled-up", "inserted-in", "covered", "tumbled-over")
UNSTACK_EFFECTS = ("lifted-off", "disturbed")
# What the classifiers below can answer. The database declares each action's categories itself (roar.action);
# tests/sim/test_effect_categories.py keeps the two equal, since the simulator may not ask the database.
EFFECTS = {**dict.fromkeys(SINGLE_ACTIONS, SINGLE_EFFECTS), "stack": STACK_EFFECTS}


@dataclass(frozen=True)
class SingleMotion:
    """What a poke or push did to one object."""

    travel: float  # m, horizontal displacement of the centre
    dz: float  # m, vertical displacement of the centre
    tilt: float  # degrees, change of the support axis
    turn: float  # rad, integrated angular speed about horizontal axes
    finger_progress: float  # fraction of the commanded finger path covered
    visible: bool  # still on the table


def classify_single(m: SingleMotion) -> str:
    if m.tilt >= TOPPLE_TILT:
        return "toppled"
    if m.travel >= MOVED:
        return "rolled" if m.turn >= ROLL_TURN else "pushed"
    return "resisted" if m.finger_progress < FINGER_BLOCKED else "nothing"


@dataclass(frozen=True)
class Box2:
    """Axis-aligned horizontal footprint and vertical span of a body at rest."""

    x0: float
    y0: float
    x1: float
    y1: float
    z0: float
    z1: float

    @property
    def centre(self) -> tuple[float, float]:
        return (self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2

    def contains_point(self, x: float, y: float, slack: float = FOOTPRINT_SLACK) -> bool:
        return self.x0 - slack <= x <= self.x1 + slack and self.y0 - slack <= y <= self.y1 + slack

    def contains_footprint(self, other: Box2, slack: float = FOOTPRINT_SLACK) -> bool:
        return (
            self.x0 - slack <= other.x0
            and other.x1 <= self.x1 + slack
            and self.y0 - slack <= other.y0
            and other.y1 <= self.y1 + slack
        )


@dataclass(frozen=True)
class StackOutcome:
    """Where the released object A and the lower object B ended up."""

    above: Box2
    below: Box2
    below_travel: float  # m, how far B's centre moved
    touching: bool  # A and B in contact at the end
    above_on_table: bool  # A touches the table
    above_tilt: float  # degrees, how far A's up axis turned
    above_opens_down: bool  # A is open at the bottom (inverted cup, tube): it can cover
    below_opens_up: bool  # B is open at the top (cup, bowl, tube): it can contain


def classify_stack(s: StackOutcome) -> str:
    a, b = s.above, s.below
    sunk = a.z0 < b.z1 - SINK
    if s.below_travel >= B_KNOCKED:
        return "tumbled-over"
    level = s.above_tilt < LEVEL_TILT
    if s.above_opens_down and sunk and level and a.contains_footprint(b):
        return "covered"
    if (
        s.below_opens_up
        and sunk
        and (b.contains_footprint(a) or (b.contains_point(*a.centre) and not s.above_on_table))
    ):
        return "inserted-in"
    if s.touching and level and not sunk and not s.above_on_table and b.contains_point(*a.centre, slack=0.0):
        return "piled-up"
    return "tumbled-over"


def classify_unstack(rest_travel: float, rest_tilt: float) -> str:
    """What taking the top object off did to the rest: it stayed (``lifted-off``), or it moved (``disturbed``)."""
    return "lifted-off" if rest_travel < B_KNOCKED and rest_tilt < TOPPLE_TILT else "disturbed"
