"""The object library: 83+ objects in ten shape classes, each in several sizes.

Sizes are in metres, masses in kilograms. The classes follow the seed's
interaction dataset (boxes, cylinders, spheres, hollow cylinders, cups ...):
what matters for the effect of an action is the shape class, the size relative
to the other object, hollowness and its direction, and mass against the
finger's force limit.

``dims`` per shape (all lengths in metres):

* ``box``, ``plate``, ``tall-block``, ``bowl``: ``(x, y, z)`` outer extents
  (``bowl`` is an open box: four walls and a bottom);
* ``cylinder`` (upright) and ``lying-cylinder`` (axis along y): ``(radius, length)``;
* ``ball``: ``(radius,)``;
* ``tube`` (open both ends), ``cup`` (closed bottom, opening up),
  ``inverted-cup`` (opening down): ``(outer radius, height)``, walls ``WALL`` thick.
"""

from __future__ import annotations

import difflib
import json
import math
import unicodedata
from dataclasses import dataclass

WALL = 0.006  # wall thickness of hollow shapes (m)


@dataclass(frozen=True)
class SimObject:
    """One object of the library: what it is, how big, how heavy, how slippery."""

    name: str
    shape: str
    dims: tuple[float, ...]
    mass: float
    friction: float = 0.5

    @property
    def extents(self) -> tuple[float, float, float]:
        """Full axis-aligned extents (x, y, z) in its resting pose on the table."""
        d = self.dims
        if self.shape in ("box", "plate", "tall-block", "bowl"):
            return d[0], d[1], d[2]
        if self.shape == "lying-cylinder":
            return 2 * d[0], d[1], 2 * d[0]
        if self.shape == "ball":
            return 2 * d[0], 2 * d[0], 2 * d[0]
        return 2 * d[0], 2 * d[0], d[1]  # cylinder, tube, cup, inverted-cup

    @property
    def height(self) -> float:
        return self.extents[2]

    @property
    def hollow(self) -> str | None:
        """Where the object is open: 'up' (cup, bowl), 'down' (inverted cup), 'through' (tube), or None."""
        return {"cup": "up", "bowl": "up", "inverted-cup": "down", "tube": "through"}.get(self.shape)

    @property
    def opening(self) -> float:
        """Inner width of the opening (0 for solid objects)."""
        if self.hollow is None:
            return 0.0
        if self.shape == "bowl":
            return min(self.dims[0], self.dims[1]) - 2 * WALL
        return 2 * (self.dims[0] - WALL)

    def as_json(self) -> dict:
        return {"name": self.name, "shape": self.shape, "dims": list(self.dims)}


# (name prefix, shape, density kg/m³, friction, {size label: dims})
_CATALOGUE: tuple[tuple[str, str, float, float, dict[str, tuple[float, ...]]], ...] = (
    ("box", "box", 400, 0.5, {"xs": (0.04,) * 3, "small": (0.06,) * 3, "medium": (0.08,) * 3,
                              "large": (0.10,) * 3, "xl": (0.13,) * 3}),
    ("flat-box", "box", 400, 0.5, {"xs": (0.06, 0.04, 0.03), "small": (0.09, 0.05, 0.04),
                                   "medium": (0.12, 0.08, 0.05)}),
    ("box-heavy", "box", 3000, 0.7, {"large": (0.12, 0.12, 0.10), "xl": (0.16, 0.14, 0.12)}),
    ("plate", "plate", 900, 0.5, {"xs": (0.06, 0.06, 0.01), "small": (0.09, 0.08, 0.012),
                                  "medium": (0.12, 0.10, 0.012)}),
    ("board", "plate", 700, 0.5, {"small": (0.16, 0.12, 0.015), "medium": (0.20, 0.16, 0.015),
                                  "large": (0.24, 0.20, 0.02)}),
    ("tall-block", "tall-block", 500, 0.5, {"xs": (0.025, 0.025, 0.09), "small": (0.03, 0.03, 0.12),
                                            "medium": (0.035, 0.035, 0.15), "large": (0.04, 0.04, 0.18),
                                            "xl": (0.045, 0.045, 0.21), "xxl": (0.05, 0.05, 0.24),
                                            "slim": (0.02, 0.03, 0.13), "slim-tall": (0.025, 0.035, 0.2)}),
    ("cylinder", "cylinder", 500, 0.5, {"xs": (0.02, 0.04), "small": (0.025, 0.05), "medium": (0.03, 0.06),
                                        "large": (0.04, 0.07), "xl": (0.05, 0.08), "tall": (0.02, 0.14),
                                        "squat": (0.06, 0.04)}),
    ("cylinder", "cylinder", 2500, 0.5, {"heavy": (0.06, 0.09)}),
    ("lying-cylinder", "lying-cylinder", 600, 0.5, {"xs": (0.015, 0.06), "small": (0.02, 0.08),
                                                    "medium": (0.025, 0.1), "large": (0.03, 0.12),
                                                    "xl": (0.04, 0.14), "long": (0.02, 0.18), "thin": (0.01, 0.1),
                                                    "fat": (0.05, 0.1)}),
    ("ball", "ball", 300, 0.5, {"tiny": (0.012,), "xs": (0.02,), "small": (0.025,), "medium": (0.03,),
                                "large": (0.04,), "xl": (0.05,), "xxl": (0.06,), "huge": (0.07,)}),
    ("tube", "tube", 900, 0.5, {"xs": (0.03, 0.06), "small": (0.04, 0.08), "medium": (0.05, 0.1),
                                "large": (0.06, 0.12), "xl": (0.075, 0.14), "tall": (0.04, 0.16),
                                "wide": (0.09, 0.1), "short": (0.05, 0.04)}),
    ("cup", "cup", 900, 0.5, {"xs": (0.03, 0.05), "small": (0.04, 0.07), "medium": (0.05, 0.08),
                              "large": (0.06, 0.1), "xl": (0.075, 0.12), "tall": (0.04, 0.14),
                              "wide": (0.09, 0.08), "short": (0.05, 0.04), "mug": (0.045, 0.09)}),
    ("inverted-cup", "inverted-cup", 900, 0.5, {"xs": (0.03, 0.05), "small": (0.04, 0.07),
                                                "medium": (0.05, 0.08), "large": (0.06, 0.1),
                                                "xl": (0.075, 0.12), "tall": (0.04, 0.14), "wide": (0.09, 0.08),
                                                "short": (0.05, 0.04), "bucket": (0.08, 0.14)}),
    ("bowl", "bowl", 900, 0.5, {"xs": (0.07, 0.07, 0.04), "small": (0.09, 0.09, 0.05),
                                "medium": (0.11, 0.11, 0.05), "large": (0.14, 0.14, 0.06),
                                "xl": (0.18, 0.18, 0.07), "deep": (0.10, 0.10, 0.09), "tray": (0.20, 0.15, 0.03),
                                "long": (0.20, 0.10, 0.05), "xxl": (0.22, 0.22, 0.08)}),
)  # fmt: skip


def _library() -> list[SimObject]:
    return [
        SimObject(f"{prefix}-{label}", shape, dims, mass=round(_volume(shape, dims) * density, 4), friction=friction)
        for prefix, shape, density, friction, sizes in _CATALOGUE
        for label, dims in sizes.items()
    ]


def _volume(shape: str, dims: tuple[float, ...]) -> float:
    """Material volume (hollow shapes count their walls only), for masses from densities."""
    if shape in ("box", "plate", "tall-block"):
        return dims[0] * dims[1] * dims[2]
    if shape in ("cylinder", "lying-cylinder"):
        return math.pi * dims[0] ** 2 * dims[1]
    if shape == "ball":
        return 4 / 3 * math.pi * dims[0] ** 3
    if shape == "bowl":
        x, y, z = dims
        return x * y * z - (x - 2 * WALL) * (y - 2 * WALL) * (z - WALL)
    radius, height = dims
    shell = math.pi * (radius**2 - (radius - WALL) ** 2) * height
    return shell + (0 if shape == "tube" else math.pi * radius**2 * WALL)


LIBRARY: tuple[SimObject, ...] = tuple(_library())
BY_NAME: dict[str, SimObject] = {o.name: o for o in LIBRARY}
SHAPES: tuple[str, ...] = tuple(dict.fromkeys(o.shape for o in LIBRARY))


class UnknownObject(ValueError):
    """A name that is not in the library."""


def select(spec: str) -> list[SimObject]:
    """``all`` or a comma-separated list of names → objects, with a clear error for unknown names."""
    if spec.strip().lower() == "all":
        return list(LIBRARY)
    # as ROAR stores names (roar.clean_name: NFKC, lower case): CUP-LARGE is cup-large
    names = [unicodedata.normalize("NFKC", n).strip().lower() for n in spec.split(",") if n.strip()]
    if not names:
        raise UnknownObject("no objects given: pass 'all' or a comma-separated list of names")
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        examples = ", ".join(list(BY_NAME)[:3])
        raise UnknownObject(f"unknown object(s): {'; '.join(map(_suggest, unknown))} (`roar sim objects` lists all "
                            f"{len(BY_NAME)}, e.g. {examples})")  # fmt: skip
    return [BY_NAME[n] for n in dict.fromkeys(names)]


def _suggest(name: str) -> str:
    """``name``, with the library's closest names if any: a misspelling should not send anyone to the list."""
    close = difflib.get_close_matches(name, BY_NAME, n=3, cutoff=0.6)
    return f"{name} (did you mean {' or '.join(close)}?)" if close else name


def library_json() -> str:
    return json.dumps([o.as_json() for o in LIBRARY], indent=2)
