"""Before/after pictures of one interaction, so a person can see what the simulator did."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from roar.sim import actions, perception, world
from roar.sim.dataset import Task, task_rng
from roar.sim.objects import SimObject

VIEW_EYE = (-0.38, -0.30, 0.30)
VIEW_SIZE = (480, 360)


def render(action: str, objects: list[SimObject], out: Path, seed: int = 0) -> actions.Interaction:
    """Run ``action`` on ``objects`` (stack: released object first, then the one below); save before | after."""
    actions.check_actions([action])
    if action == "stack" and len(objects) != 2:
        raise actions.UnknownAction("stack needs exactly two objects: the one released above, then the one below")
    if action != "stack" and len(objects) != 1:
        raise actions.UnknownAction(f"{action} acts on exactly one object")
    cid = world.client()
    frames: dict[str, np.ndarray] = {}

    def snapshot(moment: str) -> None:
        frames[moment] = perception.capture(cid, eye=VIEW_EYE, target=(0, 0, 0.05), size=VIEW_SIZE).rgb

    task = Task(action, objects[0].name, objects[1].name if len(objects) == 2 else None)
    other = objects[1] if len(objects) == 2 else None
    result = actions.perform(cid, action, objects[0], other, task_rng(seed, task), snapshot)
    save_pair(frames["before"], frames["after"], out, f"{action}: {' on '.join(o.name for o in objects)}",
              f"effect: {result.effect}")  # fmt: skip
    return result


def save_pair(before: np.ndarray, after: np.ndarray, out: Path, title: str, subtitle: str) -> None:
    figure, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for axis, image, label in ((axes[0], before, "before"), (axes[1], after, f"after ({subtitle})")):
        axis.imshow(image)
        axis.set_title(label)
        axis.axis("off")
    figure.suptitle(title)
    figure.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=100)
    plt.close(figure)
