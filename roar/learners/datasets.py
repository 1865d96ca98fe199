"""Synthetic data with planted structure, for tests and benchmarks.

``make_stacking_matrix`` stands in for the 83-object stacking set of the
Knowledge Propagation paper (which was hand-labelled and is not public):
objects are drawn from latent shape classes in varied sizes, and the effect of
releasing one object over another is decided by the two classes and their
relative size, then flipped at random with probability ``noise``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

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


def load_mulan(arff_path: str | Path, xml_path: str | Path) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Read a MULAN multi-label ARFF file; the XML header names the label attributes.

    Returns (X, Y, label_names) with X float features and Y a 0/1 matrix.
    """
    import xml.etree.ElementTree as ET

    from scipy.io import arff

    root = ET.parse(xml_path).getroot()
    labels = [el.attrib["name"] for el in root.iter() if el.tag.endswith("label")]
    data, meta = arff.loadarff(str(arff_path))
    names = list(meta.names())
    missing = [name for name in labels if name not in names]
    if missing:
        raise ValueError(f"labels {missing} of {xml_path} are not attributes of {arff_path}")
    features = [name for name in names if name not in labels]
    X = np.column_stack([data[name].astype(np.float64) for name in features])
    Y = np.column_stack([np.char.decode(data[name].astype(bytes)).astype(int) for name in labels])
    return X, Y, labels


@dataclass(frozen=True)
class LatentClassTable:
    table: np.ndarray  # (n, J) object array, None where missing
    complete: np.ndarray  # the same table without holes
    classes: np.ndarray
    categorical: np.ndarray  # bool per column


def make_latent_class_table(
    n_objects: int = 300,
    n_categorical: int = 12,
    n_continuous: int = 6,
    n_classes: int = 5,
    missing: float = 0.2,
    noise: float = 0.1,
    random_state: int = 0,
) -> LatentClassTable:
    """Objects from latent classes; each attribute depends on the class, then cells go missing at random.

    A categorical attribute takes its class's category with probability
    1 − noise, else a random one; a continuous attribute is its class mean plus
    Gaussian noise (sd ``noise`` × the spread of the class means).
    """
    rng = np.random.default_rng(random_state)
    classes = rng.integers(0, n_classes, n_objects)
    columns = []
    for j in range(n_categorical):
        n_levels = int(rng.integers(2, 6))
        levels = np.array([f"v{j}_{k}" for k in range(n_levels)], dtype=object)
        of_class = rng.integers(0, n_levels, n_classes)
        column = levels[of_class[classes]]
        flip = rng.random(n_objects) < noise
        column[flip] = levels[rng.integers(0, n_levels, flip.sum())]
        columns.append(column)
    for _ in range(n_continuous):
        means = rng.normal(0.0, 1.0, n_classes)
        columns.append((means[classes] + rng.normal(0.0, noise * 2.0, n_objects)).astype(object))
    complete = np.column_stack(columns).astype(object)
    table = complete.copy()
    table[rng.random(table.shape) < missing] = None
    categorical = np.array([True] * n_categorical + [False] * n_continuous)
    return LatentClassTable(table, complete, classes, categorical)
