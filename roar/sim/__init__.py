"""ROAR's physics data source: a headless pybullet world that pokes, pushes and stacks objects.

Layout: ``objects`` (the library of shapes), ``world`` (building bodies in a
fresh simulation), ``actions`` (scripted finger/gripper motions under a force
limit), ``effects`` (continuous effect → discrete category, thresholds in one
place), ``perception`` (synthetic depth camera and the seed's shape features),
``tower`` (releasing an object onto a stack at rest, rebuilt in a fresh
world, and perceiving the effect), ``dataset`` (parallel, deterministic
generation) and ``render`` (before/after pictures).
"""
