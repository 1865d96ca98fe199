"""Synthetic data with planted structure, for tests and benchmarks.

``make_stacking_matrix`` stands in for the 83-object stacking set of the
Knowledge Propagation paper (which was hand-labelled and is not public):
objects are drawn from latent shape classes in varied sizes, and the effect of
releasing one object over another is decided by the two classes and their
relative size, then flipped at random with probability ``noise``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STACK_EFFECTS = ("piled-up", "inserted-in", "covered", "tumbled-over")
POKE_EFFECTS = ("pushed", "rolled", "toppled", "resisted", "nothing")

# class: (rollable, hollow opening up, opening down, tall & thin, width range cm, height factor)
SHAPES: dict[str, tuple[bool, bool, bool, bool, tuple[float, float], float]] = {
    "box": (False, False, False, False, (4.0, 14.0), 0.8),
    "thin-plate": (False, False, False, False, (8.0, 20.0), 0.1),
    "tall-block": (False, False, False, True, (2.0, 4.0), 4.0),
    "upright-cylinder": (False, False, False, False, (3.0, 10.0), 1.5),
    "lying-cylinder": (True, False, False, False, (3.0, 8.0), 1.0),
    "sphere": (True, False, False, False, (3.0, 12.0), 1.0),
    "tube": (False, True, False, False, (5.0, 14.0), 1.2),
    "cup": (False, True, False, False, (5.0, 14.0), 1.0),
    "inverted-cup": (False, False, True, False, (5.0, 14.0), 1.0),
}

# single-object affordances (front-poke, side-poke, top-poke) per class
POKES: dict[str, tuple[str, str, str]] = {
    "box": ("pushed", "pushed", "resisted"),
    "thin-plate": ("pushed", "pushed", "resisted"),
    "tall-block": ("toppled", "toppled", "resisted"),
    "upright-cylinder": ("pushed", "pushed", "resisted"),
    "lying-cylinder": ("pushed", "rolled", "resisted"),
    "sphere": ("rolled", "rolled", "resisted"),
    "tube": ("pushed", "pushed", "nothing"),
    "cup": ("pushed", "pushed", "resisted"),
    "inverted-cup": ("pushed", "pushed", "resisted"),
}


@dataclass(frozen=True)
class StackingData:
    objects: list[str]
    shape: np.ndarray  # class name per object
    width: np.ndarray
    effect: np.ndarray  # (n, n) effect of releasing column object over row object, noisy
    clean_effect: np.ndarray  # before label noise
    basic_features: np.ndarray  # sizes and a noisy 24-bin shape histogram
    affordance_features: np.ndarray  # one-hot poke effects

    def pairs(self) -> np.ndarray:
        n = len(self.objects)
        r, c = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        return np.column_stack([r.ravel(), c.ravel()])


def stack_effect(below: str, w_below: float, above: str, w_above: float) -> str:
    """The planted rule: which effect releasing ``above`` over ``below`` has."""
    rolls_b, hollow_b, _, thin_b, _, _ = SHAPES[below]
    _, _, down_a, _, _, _ = SHAPES[above]
    if rolls_b:
        return "tumbled-over"
    if down_a and 0.85 * w_above > w_below:
        return "covered"
    if hollow_b and w_above < 0.85 * w_below:
        return "inserted-in"
    if w_above > (1.5 if thin_b else 2.5) * w_below:
        return "tumbled-over"
    return "piled-up"


def make_stacking_matrix(n_objects: int = 83, noise: float = 0.05, random_state: int = 0) -> StackingData:
    rng = np.random.default_rng(random_state)
    names = list(SHAPES)
    shape = np.array([names[i % len(names)] for i in rng.permutation(n_objects)])
    width = np.array([rng.uniform(*SHAPES[s][4]) for s in shape])
    height = np.array([w * SHAPES[s][5] * rng.uniform(0.8, 1.2) for s, w in zip(shape, width, strict=True)])
    clean = np.array(
        [[stack_effect(shape[b], width[b], shape[a], width[a]) for a in range(n_objects)] for b in range(n_objects)]
    )
    effect = clean.copy()
    flip = rng.random(clean.shape) < noise
    for b, a in zip(*np.nonzero(flip), strict=True):
        effect[b, a] = rng.choice([e for e in STACK_EFFECTS if e != clean[b, a]])
    prototypes = {s: rng.dirichlet(np.ones(24) * 0.5) for s in names}
    histogram = np.array([prototypes[s] + rng.normal(0, 0.03, 24) for s in shape])
    dims = np.column_stack([width, height, width]) * rng.normal(1.0, 0.05, (n_objects, 3))
    basic = np.column_stack([dims, histogram])
    affordance = np.array([[float(POKES[s][a] == e) for a in range(3) for e in POKE_EFFECTS] for s in shape])
    return StackingData(
        objects=[f"obj{i:03d}" for i in range(n_objects)],
        shape=shape,
        width=width,
        effect=effect,
        clean_effect=clean,
        basic_features=basic,
        affordance_features=affordance,
    )
