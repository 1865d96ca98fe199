"""The tower monitor's world on the simulator: each release runs in pybullet, on the catalogue's objects.

:class:`SimTowerWorld` is the :class:`~roar.planning.tower_monitor.TowerWorld`
port on :mod:`roar.sim.tower`: it keeps the tower's state at rest, rebuilds it
in a fresh world for every release (one DIRECT client per process) and
perceives the effect with the classifier the simulator's datasets use. It
lives here, above both, because the planner may not import the simulator
and the simulator knows nothing of planning.
"""

from __future__ import annotations

import hashlib

import numpy as np

from roar.planning.tower_monitor import Released
from roar.sim import perception, world
from roar.sim import tower as sim_tower
from roar.sim.objects import BY_NAME, SimObject, select

VIEW_DIRECTION = np.array([-0.7, -0.55, 0.45])  # a person's view of the tower, from the front, left and above
VIEW_SIZE = (360, 300)


def objects(spec: str) -> list[SimObject]:
    """The catalogue's objects named in ``spec`` (comma-separated); UnknownObject says how to list them."""
    return select(spec)


class SimTowerWorld:
    """One tower in the simulator. Each release gets its own random stream, from the seed and what came before."""

    def __init__(self, seed: int = 0) -> None:
        self.cid = world.client()
        self.seed = seed
        self.tower: sim_tower.Tower | None = None
        self.releases = 0

    def place(self, obj: str) -> Released:
        if self.tower is not None:
            raise ValueError(f"the tower is started already ({', '.join(self.tower.names)})")
        self.tower = sim_tower.start(self.cid, BY_NAME[obj])
        return Released(None, None, self.tower.height)

    def release(self, obj: str) -> Released:
        if self.tower is None:
            raise ValueError(f"{obj} cannot be released onto a tower that is not started: place an object first")
        step = sim_tower.stack_onto(self.cid, self.tower, BY_NAME[obj], self._rng(obj))
        self.releases += 1
        self.tower = step.tower
        return Released(step.onto, step.effect, step.tower.height, step.details)

    def unstack(self) -> Released:
        """Take the top object off (the monitor's recovery); the rest settles and is perceived."""
        if self.tower is None:
            raise ValueError("there is no tower to take an object off: place an object first")
        removal = sim_tower.unstack(self.cid, self.tower)
        self.tower = removal.tower
        if removal.tower is None:
            return Released(None, removal.effect, 0.0, removal.details)
        return Released(removal.tower.top, removal.effect, removal.tower.height, removal.details)

    def picture(self) -> np.ndarray:
        """The tower as it stands, seen from the front and above (RGB)."""
        if self.tower is None:
            raise ValueError("no tower yet")
        sim_tower.rebuild(self.cid, self.tower)
        target = np.array([0.0, 0.0, self.tower.height / 2])
        eye = target + VIEW_DIRECTION * max(0.3, 2.2 * self.tower.height)  # the tower fills the picture, short or tall
        return perception.capture(self.cid, eye=tuple(eye), target=tuple(target), size=VIEW_SIZE).rgb

    def _rng(self, obj: str) -> np.random.Generator:
        names = ",".join(self.tower.names if self.tower else ())
        key = f"{self.seed}|tower|{names}|{obj}|{self.releases}".encode()
        return np.random.default_rng(int.from_bytes(hashlib.blake2b(key, digest_size=8).digest(), "little"))
