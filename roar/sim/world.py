"""Building a fresh pybullet world: a finite table and the library's objects as rigid bodies.

One DIRECT client per process (`client()`); every trial starts with
`reset()`, which calls resetSimulation -- the only way pybullet frees shapes
made with createCollisionShape, so memory stays flat over thousands of trials.
Hollow objects are compound collision shapes (a ring of wall segments, plus a
bottom or a top disk), and every body has a matching visual shape so the
camera sees what the physics sees.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from roar.sim.bullet import pb
from roar.sim.objects import WALL, SimObject

TIME_STEP = 1.0 / 240.0
TABLE_HALF = (0.6, 0.6, 0.025)  # the table top is z = 0; objects off it have fallen
RING_SEGMENTS = 12  # pybullet keeps at most 16 children of a compound shape; a ring + cap must fit
MAX_COMPOUND_PARTS = 16
COLOURS = {
    "box": (0.80, 0.45, 0.20, 1),
    "plate": (0.55, 0.55, 0.60, 1),
    "tall-block": (0.85, 0.70, 0.25, 1),
    "cylinder": (0.25, 0.55, 0.80, 1),
    "lying-cylinder": (0.20, 0.70, 0.55, 1),
    "ball": (0.85, 0.25, 0.25, 1),
    "tube": (0.55, 0.35, 0.75, 1),
    "cup": (0.30, 0.75, 0.30, 1),
    "inverted-cup": (0.75, 0.30, 0.55, 1),
    "bowl": (0.95, 0.85, 0.55, 1),
}
IDENTITY = (0.0, 0.0, 0.0, 1.0)
LYING = tuple(pb.getQuaternionFromEuler((math.pi / 2, 0.0, 0.0)))  # cylinder axis from z to y

_client: int | None = None


def client() -> int:
    """This process's DIRECT physics client, created on first use."""
    global _client
    if _client is None:
        _client = pb.connect(pb.DIRECT)
    return _client


@dataclass(frozen=True)
class Part:
    """One primitive of a (possibly compound) shape, in the body frame."""

    kind: int
    position: tuple[float, float, float]
    half_extents: tuple[float, float, float] = (0, 0, 0)
    radius: float = 0.0
    length: float = 0.0
    orientation: tuple[float, float, float, float] = IDENTITY


def parts(obj: SimObject) -> list[Part]:
    """The primitives of an object, body frame at the centre of its bounding box."""
    d, shape = obj.dims, obj.shape
    if shape in ("box", "plate", "tall-block"):
        return [Part(pb.GEOM_BOX, (0, 0, 0), half_extents=(d[0] / 2, d[1] / 2, d[2] / 2))]
    if shape == "cylinder":
        return [Part(pb.GEOM_CYLINDER, (0, 0, 0), radius=d[0], length=d[1])]
    if shape == "lying-cylinder":
        return [Part(pb.GEOM_CYLINDER, (0, 0, 0), radius=d[0], length=d[1], orientation=LYING)]
    if shape == "ball":
        return [Part(pb.GEOM_SPHERE, (0, 0, 0), radius=d[0])]
    if shape == "bowl":
        x, y, z = d[0] / 2, d[1] / 2, d[2] / 2
        t = WALL / 2
        return [
            Part(pb.GEOM_BOX, (0, 0, -z + t), half_extents=(x, y, t)),
            Part(pb.GEOM_BOX, (x - t, 0, t), half_extents=(t, y, z - t)),
            Part(pb.GEOM_BOX, (-x + t, 0, t), half_extents=(t, y, z - t)),
            Part(pb.GEOM_BOX, (0, y - t, t), half_extents=(x - 2 * t, t, z - t)),
            Part(pb.GEOM_BOX, (0, -y + t, t), half_extents=(x - 2 * t, t, z - t)),
        ]
    radius, height = d
    ring = _ring(radius, height)
    cap = WALL / 2
    if shape == "cup":
        return [*ring, Part(pb.GEOM_CYLINDER, (0, 0, -height / 2 + cap), radius=radius, length=WALL)]
    if shape == "inverted-cup":
        return [*ring, Part(pb.GEOM_CYLINDER, (0, 0, height / 2 - cap), radius=radius, length=WALL)]
    return ring  # tube


def _ring(radius: float, height: float) -> list[Part]:
    """A hollow cylinder wall as RING_SEGMENTS boxes, slightly overlapping so nothing slips between them."""
    middle = radius - WALL / 2
    half_width = middle * math.tan(math.pi / RING_SEGMENTS) * 1.08
    out = []
    for k in range(RING_SEGMENTS):
        angle = 2 * math.pi * k / RING_SEGMENTS
        out.append(
            Part(
                pb.GEOM_BOX,
                (middle * math.cos(angle), middle * math.sin(angle), 0.0),
                half_extents=(WALL / 2, half_width, height / 2),
                orientation=tuple(pb.getQuaternionFromEuler((0, 0, angle))),
            )
        )
    return out


def reset(cid: int) -> int:
    """Empty the world (freeing every shape), set gravity and time step, build the table; return its id."""
    pb.resetSimulation(physicsClientId=cid)
    pb.setGravity(0, 0, -9.81, physicsClientId=cid)
    pb.setTimeStep(TIME_STEP, physicsClientId=cid)
    pb.setPhysicsEngineParameter(numSolverIterations=30, deterministicOverlappingPairs=1, physicsClientId=cid)
    shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=TABLE_HALF, physicsClientId=cid)
    visual = pb.createVisualShape(
        pb.GEOM_BOX, halfExtents=TABLE_HALF, rgbaColor=(0.93, 0.93, 0.90, 1), physicsClientId=cid
    )
    table = pb.createMultiBody(0, shape, visual, basePosition=(0, 0, -TABLE_HALF[2]), physicsClientId=cid)
    pb.changeDynamics(table, -1, lateralFriction=0.5, physicsClientId=cid)
    return table


def spawn(
    cid: int,
    obj: SimObject,
    xy: Sequence[float] = (0.0, 0.0),
    bottom: float = 0.0,
    yaw: float = 0.0,
) -> int:
    """Create ``obj`` with its bottom at height ``bottom`` above the table top, at ``xy``; return its body id."""
    return place(cid, obj, (xy[0], xy[1], bottom + obj.height / 2), tuple(pb.getQuaternionFromEuler((0, 0, yaw))))


def place(cid: int, obj: SimObject, position: Sequence[float], orientation: Sequence[float]) -> int:
    """Create ``obj`` with its centre at ``position`` and the given orientation (a quaternion); return its body id.

    What :func:`spawn` builds on, and how a stack at rest is rebuilt in a fresh
    world: every body back at the pose it came to rest in.
    """
    pieces = parts(obj)
    if len(pieces) > MAX_COMPOUND_PARTS:  # pybullet would silently drop the rest
        raise ValueError(f"{obj.name}: {len(pieces)} collision parts, pybullet keeps only {MAX_COMPOUND_PARTS}")
    geometry = {
        "shapeTypes": [p.kind for p in pieces],
        "radii": [p.radius for p in pieces],
        "halfExtents": [p.half_extents for p in pieces],
        "lengths": [p.length for p in pieces],
        "physicsClientId": cid,
    }
    positions, orientations = [p.position for p in pieces], [p.orientation for p in pieces]
    collision = pb.createCollisionShapeArray(
        **geometry, collisionFramePositions=positions, collisionFrameOrientations=orientations
    )
    visual = pb.createVisualShapeArray(**geometry, visualFramePositions=positions, visualFrameOrientations=orientations)
    body = pb.createMultiBody(
        obj.mass,
        collision,
        visual,
        basePosition=tuple(position),
        baseOrientation=tuple(orientation),
        physicsClientId=cid,
    )
    rolling = 0.0 if obj.shape in ("ball", "lying-cylinder") else 0.002  # rollers roll freely
    pb.changeDynamics(
        body,
        -1,
        lateralFriction=obj.friction,
        rollingFriction=rolling,
        spinningFriction=0.002,
        physicsClientId=cid,
    )
    pb.changeVisualShape(body, -1, rgbaColor=COLOURS[obj.shape], physicsClientId=cid)
    return body


def step(cid: int, steps: int) -> None:
    for _ in range(steps):
        pb.stepSimulation(physicsClientId=cid)


REST_SPEED = 2e-3  # m/s and rad/s: below this every body counts as at rest
REST_CHECK = 24  # steps between rest checks (0.1 s)


def settle(cid: int, bodies: list[int], min_steps: int, max_steps: int) -> int:
    """Step until every body is at rest (checked every 0.1 s after ``min_steps``), at most ``max_steps``.

    Most interactions are over long before the worst case, so this halves the
    cost of a dataset without cutting short a slow topple. Returns the steps taken.
    """
    taken = 0
    while taken < max_steps:
        chunk = min(REST_CHECK, max_steps - taken)
        step(cid, chunk)
        taken += chunk
        if taken >= min_steps and all(at_rest(cid, b) for b in bodies):
            break
    return taken


def at_rest(cid: int, body: int) -> bool:
    linear, angular = pb.getBaseVelocity(body, physicsClientId=cid)
    return max(map(abs, (*linear, *angular))) < REST_SPEED
