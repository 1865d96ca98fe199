"""Stacking onto a tower: release an object over a stack at rest, and perceive what it did.

A tower is its objects in the order they were added, each with the pose it
came to rest in. Every step rebuilds the world from that state
(``world.reset``, i.e. resetSimulation, then every body back at its pose:
one client per process, memory stays flat), holds the new object level
above the stack's highest point, centred over the object added last (with
the pair trials' release error), lets it go and lets everything settle.

The effect is perceived with the pair classifier of :mod:`roar.sim.effects`,
applied between the released object and each object of the stack, latest
first: the first object it went into or came down around (inserted-in,
covered) is the one it interacted with; else the first it rests on
(piled-up); else it tumbled over, as it also did when any object of the
stack was knocked ``B_KNOCKED`` or further. So a box released over a ball
that lies in a cup, and caught by the cup's rim, has piled up on the cup:
what a pair trial of that cup and that box says too, so what the tower
teaches ROAR agrees with what the pair trials teach it.

A step that tumbles is undone: the released object goes back to the free
objects and the stack keeps the state it had before (a robot would pick the
object up and tidy the stack; the simulator restores the saved state rather
than simulating the tidying).

:func:`unstack` takes the top object off again (a robot lifting it straight
up: the body is taken out of the world), lets the rest settle and perceives
whether the rest stayed (:func:`~roar.sim.effects.classify_unstack`): how a
monitor recovers from a step that went wrong without starting over.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from roar.sim import world
from roar.sim.actions import (
    RELEASE_GAP,
    RELEASE_JITTER,
    STACK_MIN_STEPS,
    STACK_STEPS,
    Interaction,
    Snapshot,
    bounds,
    on_table,
    pose,
    release_details,
    tilt,
    visible,
)
from roar.sim.bullet import pb
from roar.sim.effects import StackOutcome, classify_stack, classify_unstack
from roar.sim.objects import BY_NAME, SimObject

CONTAINED = ("inserted-in", "covered")  # the released object went into, or came down around, that object


@dataclass(frozen=True)
class Placed:
    """One object of a tower and the pose it rests in."""

    name: str
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]


@dataclass(frozen=True)
class Tower:
    """A stack at rest: its objects bottom-first in the order they were added, and its height in metres."""

    placed: tuple[Placed, ...]
    height: float

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.placed]

    @property
    def top(self) -> str:
        """The object added last: the one the next object is aimed at."""
        return self.placed[-1].name


@dataclass(frozen=True)
class TowerStep:
    """One release over a tower: what it did, to which object of the stack, and the tower after it."""

    released: str
    onto: str  # the object of the stack the effect was perceived against
    effect: str
    details: dict[str, float]
    tower: Tower  # after the step; the tower before it when the released object tumbled over

    def interaction(self) -> Interaction:
        """The observation ROAR stores: stack, the object below (``onto``), the released one."""
        return Interaction("stack", self.onto, self.released, self.effect, self.details)


@dataclass(frozen=True)
class Removal:
    """The top object taken off a tower: whether the rest stayed, and the rest at rest (None: nothing is left)."""

    removed: str
    effect: str  # lifted-off | disturbed
    details: dict[str, float]
    tower: Tower | None


def _no_snapshot(_: str) -> None:
    return None


def start(cid: int, obj: SimObject) -> Tower:
    """A tower of one: ``obj`` alone in the middle of the table, at rest."""
    world.reset(cid)
    body = world.spawn(cid, obj)
    world.settle(cid, [body], min_steps=world.REST_CHECK, max_steps=STACK_STEPS)
    return _state(cid, [(obj, body)])


def stack_onto(
    cid: int, tower: Tower, above: SimObject, rng: np.random.Generator, snapshot: Snapshot = _no_snapshot
) -> TowerStep:
    """Release ``above`` over ``tower`` (rebuilt in a fresh world), let it settle, perceive the effect."""
    if above.name in tower.names:
        raise ValueError(f"{above.name} is already in the tower ({', '.join(tower.names)})")
    table, bodies = rebuild(cid, tower)
    x, y, _ = tower.placed[-1].position
    aim = rng.normal(0.0, RELEASE_JITTER, size=2)
    upper = world.spawn(cid, above, xy=(x + float(aim[0]), y + float(aim[1])), bottom=tower.height + RELEASE_GAP)
    starts = [pose(cid, body)[0] for _, body in bodies]
    start_above, start_rot = pose(cid, upper)
    snapshot("before")
    world.settle(cid, [upper, *(body for _, body in bodies)], min_steps=STACK_MIN_STEPS, max_steps=STACK_STEPS)
    snapshot("after")
    end_above, end_rot = pose(cid, upper)
    travel = max(
        float(np.linalg.norm((pose(cid, body)[0] - s)[:2])) for (_, body), s in zip(bodies, starts, strict=True)
    )
    above_tilt = tilt(above, start_rot, end_rot)
    down = bool(pb.getContactPoints(upper, table, physicsClientId=cid)) or on_table(cid, upper)
    perceived = []
    for obj, body in reversed(bodies):  # latest first
        outcome = StackOutcome(
            above=bounds(cid, upper),
            below=bounds(cid, body),
            below_travel=travel,
            touching=bool(pb.getContactPoints(upper, body, physicsClientId=cid)),
            above_on_table=down,
            above_tilt=above_tilt,
            above_opens_down=above.hollow in ("down", "through"),
            below_opens_up=obj.hollow in ("up", "through"),
        )
        perceived.append((obj.name, classify_stack(outcome)))
    onto, effect = interacted(perceived, tower.top)
    touching = any(pb.getContactPoints(upper, body, physicsClientId=cid) for _, body in bodies)
    details = release_details(end_above - start_above, above_tilt, travel, touching, down, visible(end_above),
                              objects_below=float(len(tower.placed)))  # fmt: skip
    after = tower if effect == "tumbled-over" else _state(cid, [*bodies, (above, upper)])
    return TowerStep(above.name, onto, effect, details, after)


def unstack(cid: int, tower: Tower) -> Removal:
    """Take the top object off ``tower`` (rebuilt without it in a fresh world), let the rest settle, perceive it."""
    top, rest = tower.placed[-1], tower.placed[:-1]
    if not rest:
        world.reset(cid)
        return Removal(top.name, "lifted-off", {"rest_travel": 0.0, "rest_tilt": 0.0, "objects_left": 0.0}, None)
    _, bodies = rebuild(cid, Tower(rest, tower.height))
    starts = [pose(cid, body) for _, body in bodies]
    world.settle(cid, [body for _, body in bodies], min_steps=world.REST_CHECK, max_steps=STACK_STEPS)
    ends = [pose(cid, body) for _, body in bodies]
    travel = max(float(np.linalg.norm((end[0] - start[0])[:2])) for start, end in zip(starts, ends, strict=True))
    turned = max(tilt(obj, start[1], end[1]) for (obj, _), start, end in zip(bodies, starts, ends, strict=True))
    details = {"rest_travel": round(travel, 6), "rest_tilt": round(turned, 6), "objects_left": float(len(rest))}
    return Removal(top.name, classify_unstack(travel, turned), details, _state(cid, bodies))


def interacted(perceived: Sequence[tuple[str, str]], top: str) -> tuple[str, str]:
    """The object of the stack the released one interacted with, and the effect, from per-object verdicts.

    ``perceived`` is (object, effect of the release relative to it), latest
    object first. Going into or around an object says more than resting on
    one (a ball in a cup in a cup was inserted in the inner cup); resting on
    the latest object it touches is piling up; nothing else held: tumbled
    over, against the top.
    """
    for name, effect in perceived:
        if effect in CONTAINED:
            return name, effect
    for name, effect in perceived:
        if effect == "piled-up":
            return name, effect
    return top, "tumbled-over"


def rebuild(cid: int, tower: Tower) -> tuple[int, list[tuple[SimObject, int]]]:
    """A fresh world holding ``tower``, every body at the pose it rested in: (table, [(object, body)])."""
    table = world.reset(cid)
    bodies = []
    for placed in tower.placed:
        obj = BY_NAME[placed.name]
        bodies.append((obj, world.place(cid, obj, placed.position, placed.orientation)))
    return table, bodies


def _state(cid: int, bodies: Sequence[tuple[SimObject, int]]) -> Tower:
    placed = []
    for obj, body in bodies:
        position, orientation = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
        placed.append(Placed(obj.name, tuple(position), tuple(orientation)))
    return Tower(tuple(placed), max(bounds(cid, body).z1 for _, body in bodies))
