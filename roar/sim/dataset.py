"""Generating interaction datasets: every action on every object (and pair), in parallel, reproducibly.

Each task gets its own random stream, derived from ``(seed, action, object,
other_object)`` alone, and a freshly reset world, so the result of a task does
not depend on which process ran it or in what order: the same seed gives the
same dataset, with one worker or many. Each worker process owns one DIRECT
pybullet client.
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import multiprocessing as mp
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from roar.sim import actions, perception, world
from roar.sim.objects import BY_NAME, SimObject


@dataclass(frozen=True)
class Task:
    """One interaction to simulate. For ``stack``, ``above`` is released onto ``below``."""

    action: str
    above: str
    below: str | None = None


def plan_tasks(objects: Sequence[SimObject], action_names: Sequence[str]) -> list[Task]:
    """Single-object actions on every object, stack on every ordered pair of distinct objects."""
    tasks: list[Task] = []
    for action in actions.check_actions(list(action_names)):
        if action == "stack":
            tasks += [Task("stack", a.name, b.name) for a, b in itertools.permutations(objects, 2)]
        else:
            tasks += [Task(action, o.name) for o in objects]
    return tasks


def task_rng(seed: int, task: Task) -> np.random.Generator:
    digest = hashlib.blake2b(f"{seed}|{task.action}|{task.above}|{task.below}".encode(), digest_size=8).digest()
    return np.random.default_rng(int.from_bytes(digest, "little"))


def run_task(job: tuple[int, Task]) -> actions.Interaction:
    seed, task = job
    other = BY_NAME[task.below] if task.below else None
    return actions.perform(world.client(), task.action, BY_NAME[task.above], other, task_rng(seed, task))


def _observe(job: tuple[int, str, bool]) -> tuple[str, dict[str, float]]:
    seed, name, noise = job
    rng = np.random.default_rng(int.from_bytes(hashlib.blake2b(f"{seed}|see|{name}".encode(), digest_size=8).digest()))
    return name, perception.observe(world.client(), BY_NAME[name], rng, noise)


def _parallel(function: Callable, jobs: list, workers: int) -> Iterator:
    """Results in job order; a pool of ``workers`` processes (none when 1, for tests and debugging)."""
    if workers <= 1 or len(jobs) < 8:
        yield from map(function, jobs)
        return
    # spawn: every worker starts clean and makes its own DIRECT client
    with mp.get_context("spawn").Pool(workers) as pool:
        yield from pool.imap(function, jobs, chunksize=max(1, min(32, len(jobs) // (workers * 8))))


def simulate(tasks: Sequence[Task], seed: int = 0, workers: int = 1) -> Iterator[actions.Interaction]:
    """Run ``tasks`` and yield their interactions in task order."""
    yield from _parallel(run_task, [(seed, t) for t in tasks], workers)


def observe_all(
    objects: Sequence[SimObject], seed: int = 0, noise: bool = False, workers: int = 1
) -> Iterator[tuple[str, dict[str, float]]]:
    """Shape features of each object, seen alone on the table."""
    yield from _parallel(_observe, [(seed, o.name, noise) for o in objects], workers)


def write_csv(path: Path, interactions: Iterable[actions.Interaction]) -> int:
    """``action, object, other_object, effect`` then the continuous-effect columns; returns the row count."""
    count = 0
    with Path(path).open("w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=actions.COLUMNS, restval="")
        writer.writeheader()
        for interaction in interactions:
            writer.writerow(interaction.row())
            count += 1
    return count


def read_csv(path: Path) -> list[dict[str, str]]:
    with Path(path).open(newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def batched(items: Iterable, size: int) -> Iterator[list]:
    iterator = iter(items)
    while batch := list(itertools.islice(iterator, size)):
        yield batch
