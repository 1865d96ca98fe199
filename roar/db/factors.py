"""SQL of the served affordance model: the factorisation's terms in three tables (migration 0010).

``roar.affordance_served`` evaluates them for any cell; this module writes
them, in the refit's transaction, so a reader sees the old model or the new
one, never a mix. A partial refit (``refit_touched``) changes a few hundred
rows and columns of 100,000; then only those rows are written, provided the
stored copy is the one that refit started from (same generation, one update
behind) -- otherwise, e.g. after a write that was rolled back, everything is.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import psycopg

Column = tuple[str, str | None]  # (action, role)


@dataclass(frozen=True)
class AffordanceFactors:
    """The per-cell terms: score = offset + object bias + column bias + object factor · column factor."""

    objects: Sequence[str]
    object_factors: np.ndarray
    object_bias: np.ndarray
    columns: Sequence[Column]
    column_factors: np.ndarray
    column_bias: np.ndarray
    offset: float
    temperature: float  # the learner's own: the top probability of a cell is σ(|score| / temperature)
    calibration: Sequence[Sequence[float]]  # the calibrator's θ per evidence stratum (0: ordinary, 1: unanimous
    # column, 2: one-sided sources only, 3: an object without observations, from its side features), one length
    knots: tuple[list[float], list[float]] | None
    object_observations: Sequence[int]  # per object: its observed cells (0: stratum 2)
    column_observations: Sequence[int]  # per column
    column_strata: Sequence[int]  # per column: 0 ordinary, 1 its observations agree, 2 one-sided sources only
    column_p_true: Sequence[float | None]  # per column of stratum 2: p(true) of its cells, from the value shares
    rank: int
    generation: str
    updates: int
    changed: tuple[Sequence[str], Sequence[Column]] | None  # re-solved by the last partial refit
    removed: tuple[Sequence[str], Sequence[Column]]


def write(conn: psycopg.Connection, run: int, model: AffordanceFactors) -> int:
    """Store ``model`` as the served one; returns the factor rows written. The caller commits."""
    stored = conn.execute("SELECT generation, updates FROM roar.affordance_model FOR UPDATE").fetchone()
    partial = model.changed is not None and stored == (model.generation, model.updates - 1)
    knots_x, knots_y = (None, None) if model.knots is None else model.knots
    theta = [float(v) for stratum in model.calibration for v in stratum]
    width = len(model.calibration[0])
    conn.execute(
        "INSERT INTO roar.affordance_model (model_run, score_offset, temperature, calibration, calibration_width, "
        "knots_x, knots_y, rank, generation, updates, fitted_at) VALUES (%s, %s, %s, %s, %s, %s, %s, %s, %s, %s, "
        "now()) ON CONFLICT (served) DO UPDATE SET model_run = EXCLUDED.model_run, "
        "score_offset = EXCLUDED.score_offset, temperature = EXCLUDED.temperature, "
        "calibration = EXCLUDED.calibration, calibration_width = EXCLUDED.calibration_width, "
        "knots_x = EXCLUDED.knots_x, knots_y = EXCLUDED.knots_y, rank = EXCLUDED.rank, "
        "generation = EXCLUDED.generation, updates = EXCLUDED.updates, fitted_at = EXCLUDED.fitted_at",
        (run, model.offset, model.temperature, theta, width, knots_x, knots_y, model.rank, model.generation,
         model.updates),
    )  # fmt: skip
    if not partial:
        conn.execute("DELETE FROM roar.affordance_object_factor")
        conn.execute("DELETE FROM roar.affordance_column_factor")
        rows: tuple[Sequence[int], Sequence[int]] = range(len(model.objects)), range(len(model.columns))
    else:
        assert model.changed is not None
        _delete(conn, model.removed[0], model.removed[1])
        _delete(conn, model.changed[0], model.changed[1])
        index_o = {name: i for i, name in enumerate(model.objects)}
        index_c = {name: j for j, name in enumerate(model.columns)}
        rows = [index_o[n] for n in model.changed[0]], [index_c[n] for n in model.changed[1]]
    objects = "object, factor, bias, observations"
    with conn.cursor().copy(f"COPY roar.affordance_object_factor ({objects}) FROM STDIN") as copy:
        for i in rows[0]:
            copy.write_row((model.objects[i], model.object_factors[i].tolist(), float(model.object_bias[i]),
                            int(model.object_observations[i])))  # fmt: skip
    columns = "action, role, factor, bias, observations, stratum, one_sided_p_true"
    with conn.cursor().copy(f"COPY roar.affordance_column_factor ({columns}) FROM STDIN") as copy:
        for j in rows[1]:
            action, role = model.columns[j]
            copy.write_row((action, role, model.column_factors[j].tolist(), float(model.column_bias[j]),
                            int(model.column_observations[j]), int(model.column_strata[j]),
                            model.column_p_true[j]))  # fmt: skip
    return len(rows[0]) + len(rows[1])


def clear(conn: psycopg.Connection) -> None:
    """No served model (every cell is materialised, or the table has a single category). The caller commits."""
    conn.execute("DELETE FROM roar.affordance_object_factor")
    conn.execute("DELETE FROM roar.affordance_column_factor")
    conn.execute("DELETE FROM roar.affordance_model")


def _delete(conn: psycopg.Connection, objects: Sequence[str], columns: Sequence[Column]) -> None:
    if objects:
        conn.execute("DELETE FROM roar.affordance_object_factor WHERE object = ANY(%s)", (list(objects),))
    if columns:
        actions, roles = zip(*columns, strict=True)
        conn.execute(
            "DELETE FROM roar.affordance_column_factor c USING unnest(%s::text[], %s::text[]) AS d (action, role) "
            "WHERE c.action = d.action AND c.role IS NOT DISTINCT FROM d.role",
            (list(actions), list(roles)),
        )
