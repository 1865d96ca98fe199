"""A synthetic depth camera and the seed's basic shape features per object.

The camera (TinyRenderer, so it runs headless) looks at the table from the
front and above, as the robot's depth sensor does. Each object's point cloud
comes from the segmentation mask; the features are those of the seed's
object representation:

* surface-normal histograms: the x, y and z components of the unit normals,
  8 bins each over [-1, 1] (24 values);
* sizes: the point cloud's extent along x, y and z (3 values);
* local-distance histograms: for 4 image directions, the 3-D distance from a
  point to the point a few pixels further that way, 20 bins of 0.5 cm
  (80 values) -- edges, holes and curvature show up here.

Histograms are normalised to sum to one, so features do not scale with how
many pixels an object covers. ``noise=True`` adds the depth noise of a
Kinect-like sensor (σ(z) = 1.2 mm + 1.9 mm·(z − 0.4 m)², Nguyen et al. 2012)
along each viewing ray.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from roar.sim import world
from roar.sim.bullet import pb
from roar.sim.objects import SimObject

WIDTH, HEIGHT = 240, 180
FOV = 45.0
NEAR, FAR = 0.05, 3.0
EYE = (-0.42, -0.12, 0.42)
TARGET = (0.0, 0.0, 0.04)
NORMAL_BINS = 8
DISTANCE_BINS = 20
DISTANCE_BIN_WIDTH = 0.005  # m
NEIGHBOUR_STEP = 3  # pixels
DIRECTIONS = {"up": (-1, 0), "down": (1, 0), "left": (0, -1), "right": (0, 1)}


@dataclass(frozen=True)
class Frame:
    """One camera frame: colour, metric 3-D points per pixel, and segmentation."""

    rgb: np.ndarray  # (H, W, 3) uint8
    points: np.ndarray  # (H, W, 3) world coordinates
    segmentation: np.ndarray  # (H, W) body id, -1 for background


def _matrices(eye=EYE, target=TARGET, width=WIDTH, height=HEIGHT) -> tuple[list[float], list[float]]:
    view = pb.computeViewMatrix(eye, target, (0, 0, 1))
    projection = pb.computeProjectionMatrixFOV(FOV, width / height, NEAR, FAR)
    return view, projection


def capture(
    cid: int,
    rng: np.random.Generator | None = None,
    noise: bool = False,
    eye: tuple[float, float, float] = EYE,
    target: tuple[float, float, float] = TARGET,
    size: tuple[int, int] = (WIDTH, HEIGHT),
) -> Frame:
    """Render the current world and back-project every pixel to a 3-D point."""
    width, height = size
    view, projection = _matrices(eye, target, width, height)
    _, _, rgba, depth, seg = pb.getCameraImage(
        width, height, view, projection, renderer=pb.ER_TINY_RENDERER, physicsClientId=cid
    )
    rgba = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)
    depth = np.asarray(depth, dtype=np.float64).reshape(height, width)
    seg = np.asarray(seg, dtype=np.int64).reshape(height, width)
    # pybullet matrices are column-major; un-project NDC through the inverse of projection · view
    clip_from_world = np.asarray(projection).reshape(4, 4).T @ np.asarray(view).reshape(4, 4).T
    u = (np.arange(width) + 0.5) / width * 2 - 1
    v = 1 - (np.arange(height) + 0.5) / height * 2
    ndc = np.stack(
        [np.broadcast_to(u, (height, width)), np.broadcast_to(v[:, None], (height, width)), 2 * depth - 1,
         np.ones((height, width))],
        axis=-1,
    )  # fmt: skip
    homogeneous = ndc @ np.linalg.inv(clip_from_world).T
    points = homogeneous[..., :3] / homogeneous[..., 3:4]
    if noise:
        rng = rng if rng is not None else np.random.default_rng(0)
        rays = points - np.asarray(eye)
        distance = np.linalg.norm(rays, axis=-1, keepdims=True)
        sigma = 0.0012 + 0.0019 * (distance - 0.4) ** 2
        points = points + rays / distance * rng.normal(size=distance.shape) * sigma
    segmentation = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
    return Frame(rgb=rgba[..., :3].copy(), points=points, segmentation=segmentation)


def feature_names() -> list[str]:
    names = [f"normal_{axis}_{k}" for axis in "xyz" for k in range(NORMAL_BINS)]
    names += ["size_x", "size_y", "size_z"]
    names += [f"distance_{d}_{k:02d}" for d in DIRECTIONS for k in range(DISTANCE_BINS)]
    return names


def _histogram(values: np.ndarray, bins: int, low: float, high: float) -> np.ndarray:
    if values.size == 0:
        return np.zeros(bins)
    counts, _ = np.histogram(np.clip(values, low, np.nextafter(high, low)), bins=bins, range=(low, high))
    return counts / counts.sum()


def object_features(frame: Frame, body: int, eye: tuple[float, float, float] = EYE) -> dict[str, float]:
    """The 107 shape features of one body seen in ``frame`` (zeros if the camera cannot see it)."""
    mask = frame.segmentation == body
    p = frame.points
    # normals from central differences where the whole 3 × 3 neighbourhood is on the object
    inner = mask[1:-1, 1:-1] & mask[:-2, 1:-1] & mask[2:, 1:-1] & mask[1:-1, :-2] & mask[1:-1, 2:]
    du = p[1:-1, 2:] - p[1:-1, :-2]
    dv = p[2:, 1:-1] - p[:-2, 1:-1]
    normals = np.cross(du, dv)[inner]
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = normals[length[:, 0] > 1e-12] / length[length[:, 0] > 1e-12]
    towards_eye = np.asarray(eye) - p[1:-1, 1:-1][inner][length[:, 0] > 1e-12]
    normals *= np.sign(np.sum(normals * towards_eye, axis=1, keepdims=True) + 1e-12)
    values: list[float] = []
    for axis in range(3):
        values.extend(_histogram(normals[:, axis], NORMAL_BINS, -1.0, 1.0))
    cloud = p[mask]
    values.extend(cloud.max(axis=0) - cloud.min(axis=0) if len(cloud) else np.zeros(3))
    height, width = mask.shape
    rows, cols = np.nonzero(mask)
    for dr, dc in DIRECTIONS.values():
        r2 = np.clip(rows + dr * NEIGHBOUR_STEP, 0, height - 1)
        c2 = np.clip(cols + dc * NEIGHBOUR_STEP, 0, width - 1)
        distance = np.linalg.norm(p[rows, cols] - p[r2, c2], axis=1)
        values.extend(_histogram(distance, DISTANCE_BINS, 0.0, DISTANCE_BINS * DISTANCE_BIN_WIDTH))
    return {name: round(float(v), 6) for name, v in zip(feature_names(), values, strict=True)}


def observe(cid: int, obj: SimObject, rng: np.random.Generator, noise: bool = False) -> dict[str, float]:
    """Place ``obj`` alone on the table, look at it, and return its features."""
    world.reset(cid)
    body = world.spawn(cid, obj)
    return object_features(capture(cid, rng, noise), body)
