"""The actions: short scripted motions of a finger or pusher under a force limit, and stack-by-release.

A finger is a small sphere held by a fixed constraint to a moving target
point; the constraint's ``maxForce`` is the finger's strength, so an object
too heavy or too well supported stops the finger (``resisted``) by physics,
not by a rule. Each action returns the continuous effect (pose changes,
finger progress, contacts) and its discrete category (`sim.effects`).

Object roles follow ROAR's schema: for ``stack``, ``object`` is the one below
and ``other_object`` the one released above it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from roar.sim import world
from roar.sim.bullet import pb
from roar.sim.effects import (
    ACTIONS,
    ON_TABLE,
    SINGLE_ACTIONS,
    Box2,
    SingleMotion,
    StackOutcome,
    classify_single,
    classify_stack,
)
from roar.sim.objects import SimObject

FINGER_RADIUS = 0.008
FINGER_SPEED = 0.2  # m/s
POKE_FORCE = 4.0  # N, the finger's strength
PUSH_FORCE = 25.0  # N, the pusher's strength
PUSHER_HALF = (0.01, 0.12, 0.015)
APPROACH = 0.03  # m of free travel before the object's bounding box
POKE_DEPTH = 0.06  # m the finger is commanded into the object's space
PUSH_DEPTH = 0.12
POKE_HEIGHT = 0.7  # front/side pokes hit at this fraction of the object's height
SETTLE_STEPS = 150  # at most, after the motion (0.625 s); less once the object is at rest
RELEASE_GAP = 0.012  # m between B's top and A's bottom at release
STACK_STEPS = 300  # at most, after the release (1.25 s); less once both objects are at rest
STACK_MIN_STEPS = 72  # at least (0.3 s): the released object needs that to fall and land
JITTER = 0.002  # m, standard deviation of a poke's aim error
RELEASE_JITTER = 0.006  # m, standard deviation of the release point's error (a real hand is not exact)

CONTINUOUS = {
    "single": ("dx", "dy", "dz", "travel", "tilt", "turn", "finger_progress", "finger_contact", "visible"),
    "stack": (
        "dx",
        "dy",
        "dz",
        "above_tilt",
        "below_travel",
        "touching",
        "above_on_table",
        "visible",
    ),
}
COLUMNS = ("action", "object", "other_object", "effect", *dict.fromkeys(CONTINUOUS["single"] + CONTINUOUS["stack"]))


class UnknownAction(ValueError):
    """An action name ROAR's simulator cannot perform."""


@dataclass(frozen=True)
class Interaction:
    """One simulated interaction: the row ROAR stores, continuous effect in ``details``."""

    action: str
    object: str
    other_object: str | None
    effect: str
    details: dict[str, float]

    def row(self) -> dict[str, Any]:
        return {"action": self.action, "object": self.object, "other_object": self.other_object,
                "effect": self.effect, **self.details}  # fmt: skip

    @property
    def pair(self) -> tuple[str, str]:
        """(the object below, the one placed on it) of a paired action such as stack."""
        if self.other_object is None:
            raise ValueError(f"{self.action} of {self.object} acts on one object: it has no pair")
        return (self.object, self.other_object)


def check_actions(names: list[str]) -> list[str]:
    unknown = [n for n in names if n not in ACTIONS]
    if unknown or not names:
        raise UnknownAction(
            f"unknown action(s): {', '.join(unknown) or '(none given)'}; choose from {', '.join(ACTIONS)}"
        )
    return names


def pose(cid: int, body: int) -> tuple[np.ndarray, np.ndarray]:
    """A body's centre and rotation matrix."""
    position, orientation = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
    return np.array(position), np.array(pb.getMatrixFromQuaternion(orientation)).reshape(3, 3)


def _support_axis(obj: SimObject) -> np.ndarray:
    """Body-frame axis whose turning means the object now rests on another face.

    A lying cylinder rolls about its own axis, so its axis (body y) must stay
    horizontal; for everything else the body's up axis must stay up. A ball
    has no support face (tilt is 0 by definition).
    """
    return np.array([0.0, 1.0, 0.0]) if obj.shape == "lying-cylinder" else np.array([0.0, 0.0, 1.0])


def tilt(obj: SimObject, before: np.ndarray, after: np.ndarray) -> float:
    """Degrees the object's support axis turned between two rotation matrices (0 for a ball)."""
    if obj.shape == "ball":
        return 0.0
    axis = _support_axis(obj)
    a, b = before @ axis, after @ axis
    cosine = float(np.clip(abs(a @ b) if obj.shape == "lying-cylinder" else a @ b, -1.0, 1.0))
    return math.degrees(math.acos(cosine))


def bounds(cid: int, body: int) -> Box2:
    """A body's axis-aligned bounding box, as the effect rules read it."""
    (x0, y0, z0), (x1, y1, z1) = pb.getAABB(body, -1, physicsClientId=cid)
    return Box2(x0, y0, x1, y1, z0, z1)


def on_table(cid: int, body: int) -> bool:
    """Whether the body's bottom is down at the table top."""
    (_, _, z0), (_, _, _) = pb.getAABB(body, -1, physicsClientId=cid)
    return z0 < ON_TABLE


def visible(position: np.ndarray) -> bool:
    """Whether a centre is still above the table (not fallen off it)."""
    return bool(abs(position[0]) < world.TABLE_HALF[0] and abs(position[1]) < world.TABLE_HALF[1] and position[2] > 0)


def _horizontal_turn(cid: int, body: int) -> float:
    _, omega = pb.getBaseVelocity(body, physicsClientId=cid)
    return math.hypot(omega[0], omega[1]) * world.TIME_STEP


def _make_actuator(cid: int, action: str, start: np.ndarray) -> tuple[int, int]:
    """The moving body (finger sphere, or flat pusher) and the constraint that drives it."""
    if action == "push":
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=PUSHER_HALF, physicsClientId=cid)
        visual = pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=PUSHER_HALF, rgbaColor=(0.2, 0.2, 0.2, 1), physicsClientId=cid
        )
    else:
        shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=FINGER_RADIUS, physicsClientId=cid)
        visual = pb.createVisualShape(
            pb.GEOM_SPHERE, radius=FINGER_RADIUS, rgbaColor=(0.2, 0.2, 0.2, 1), physicsClientId=cid
        )
    body = pb.createMultiBody(0.05, shape, visual, basePosition=start.tolist(), physicsClientId=cid)
    pb.changeDynamics(body, -1, lateralFriction=0.3, physicsClientId=cid)
    constraint = pb.createConstraint(
        body, -1, -1, -1, pb.JOINT_FIXED, (0, 0, 0), (0, 0, 0), start.tolist(), physicsClientId=cid
    )
    pb.changeConstraint(constraint, start.tolist(), maxForce=PUSH_FORCE if action == "push" else POKE_FORCE,
                        physicsClientId=cid)  # fmt: skip
    return body, constraint


def _finger_path(action: str, obj: SimObject, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Start point and unit direction of the motion, aimed at the object's centre line (with a small error)."""
    ex, ey, h = obj.extents
    aim = rng.normal(0.0, JITTER, size=2)
    side_height = float(np.clip(POKE_HEIGHT * h, FINGER_RADIUS + 0.001, max(h - FINGER_RADIUS, FINGER_RADIUS + 0.001)))
    if action == "front-poke":
        return np.array([-(ex / 2 + APPROACH), aim[0], side_height]), np.array([1.0, 0.0, 0.0])
    if action == "side-poke":
        return np.array([aim[0], -(ey / 2 + APPROACH), side_height]), np.array([0.0, 1.0, 0.0])
    if action == "top-poke":
        return np.array([aim[0], aim[1], h + APPROACH]), np.array([0.0, 0.0, -1.0])
    return np.array([-(ex / 2 + APPROACH), aim[0], PUSHER_HALF[2] + 0.001]), np.array([1.0, 0.0, 0.0])


def _path_length(action: str, obj: SimObject) -> float:
    if action == "top-poke":
        return APPROACH + 0.6 * obj.height
    return APPROACH + (PUSH_DEPTH if action == "push" else POKE_DEPTH)


Snapshot = Callable[[str], None]  # called with "before" and "after", e.g. to take pictures


def _no_snapshot(_: str) -> None:
    return None


def single(
    cid: int, action: str, obj: SimObject, rng: np.random.Generator, snapshot: Snapshot = _no_snapshot
) -> Interaction:
    """Poke or push one object standing alone on the table."""
    world.reset(cid)
    body = world.spawn(cid, obj)
    start_pos, start_rot = pose(cid, body)
    origin, direction = _finger_path(action, obj, rng)
    finger, constraint = _make_actuator(cid, action, origin)
    snapshot("before")
    length = _path_length(action, obj)
    steps = max(1, math.ceil(length / (FINGER_SPEED * world.TIME_STEP)))
    turn, contact = 0.0, False
    for k in range(1, steps + 1):
        target = origin + direction * length * k / steps
        pb.changeConstraint(constraint, target.tolist(), physicsClientId=cid)
        pb.stepSimulation(physicsClientId=cid)
        turn += _horizontal_turn(cid, body)
        if not contact:
            contact = bool(pb.getContactPoints(finger, body, physicsClientId=cid))
    taken = 0
    while taken < SETTLE_STEPS:  # let it come to rest, still integrating how it turns
        pb.stepSimulation(physicsClientId=cid)
        turn += _horizontal_turn(cid, body)
        taken += 1
        if taken % world.REST_CHECK == 0 and world.at_rest(cid, body):
            break
    snapshot("after")
    end_pos, end_rot = pose(cid, body)
    finger_end, _ = pose(cid, finger)
    progress = float((finger_end - origin) @ direction / length)
    delta = end_pos - start_pos
    motion = SingleMotion(
        travel=float(math.hypot(delta[0], delta[1])),
        dz=float(delta[2]),
        tilt=tilt(obj, start_rot, end_rot),
        turn=turn,
        finger_progress=progress,
        visible=visible(end_pos),
    )
    details = {
        "dx": float(delta[0]),
        "dy": float(delta[1]),
        "dz": motion.dz,
        "travel": motion.travel,
        "tilt": motion.tilt,
        "turn": motion.turn,
        "finger_progress": progress,
        "finger_contact": float(contact),
        "visible": float(motion.visible),
    }
    return Interaction(action, obj.name, None, classify_single(motion), {k: round(v, 6) for k, v in details.items()})


def stack(
    cid: int, above: SimObject, below: SimObject, rng: np.random.Generator, snapshot: Snapshot = _no_snapshot
) -> Interaction:
    """Hold ``above`` level over ``below`` (centres aligned, small aim error), release it, let it settle."""
    table = world.reset(cid)
    lower = world.spawn(cid, below)
    aim = rng.normal(0.0, RELEASE_JITTER, size=2)
    upper = world.spawn(cid, above, xy=(float(aim[0]), float(aim[1])), bottom=below.height + RELEASE_GAP)
    start_below, _ = pose(cid, lower)
    start_above, start_rot = pose(cid, upper)
    snapshot("before")
    world.settle(cid, [upper, lower], min_steps=STACK_MIN_STEPS, max_steps=STACK_STEPS)
    snapshot("after")
    end_above, end_rot = pose(cid, upper)
    end_below, _ = pose(cid, lower)
    above_tilt = 0.0 if above.shape == "ball" else tilt(above, start_rot, end_rot)
    outcome = StackOutcome(
        above=bounds(cid, upper),
        below=bounds(cid, lower),
        below_travel=float(np.linalg.norm((end_below - start_below)[:2])),
        touching=bool(pb.getContactPoints(upper, lower, physicsClientId=cid)),
        above_on_table=bool(pb.getContactPoints(upper, table, physicsClientId=cid)) or on_table(cid, upper),
        above_tilt=above_tilt,
        above_opens_down=above.hollow in ("down", "through"),
        below_opens_up=below.hollow in ("up", "through"),
    )
    details = release_details(end_above - start_above, above_tilt, outcome.below_travel, outcome.touching,
                              outcome.above_on_table, visible(end_above) and visible(end_below))  # fmt: skip
    return Interaction("stack", below.name, above.name, classify_stack(outcome), details)


def release_details(
    moved: np.ndarray,
    above_tilt: float,
    below_travel: float,
    touching: bool,
    on_table: bool,
    seen: bool,
    **more: float,
) -> dict[str, float]:
    """What a release measured, as stored in an interaction's details: the released object's displacement,
    its tilt, how far the object(s) below travelled, contact, whether it ended on the table, and visibility."""
    details = {
        "dx": float(moved[0]),
        "dy": float(moved[1]),
        "dz": float(moved[2]),
        "above_tilt": above_tilt,
        "below_travel": below_travel,
        "touching": float(touching),
        "above_on_table": float(on_table),
        "visible": float(seen),
        **more,
    }
    return {k: round(v, 6) for k, v in details.items()}


def perform(
    cid: int,
    action: str,
    obj: SimObject,
    other: SimObject | None,
    rng: np.random.Generator,
    snapshot: Snapshot = _no_snapshot,
) -> Interaction:
    """Run one action. For ``stack``, ``obj`` is released above ``other``."""
    if action == "stack":
        if other is None:
            raise UnknownAction("stack needs two objects: the one released above, then the one below")
        return stack(cid, obj, other, rng, snapshot)
    if action not in SINGLE_ACTIONS:
        raise UnknownAction(f"unknown action '{action}'; choose from {', '.join(ACTIONS)}")
    if other is not None:
        raise UnknownAction(f"{action} acts on one object, got two")
    return single(cid, action, obj, rng, snapshot)
