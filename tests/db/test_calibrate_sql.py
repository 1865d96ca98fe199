"""roar.calibrate_top (SQL, the served view's calibration) and Calibrator.top (Python) are the same function."""

from __future__ import annotations

import numpy as np
import psycopg

from roar.learners.calibration import Calibrator


def test_sql_and_python_agree_on_random_calibrators_and_cells(db):
    rng = np.random.default_rng(0)
    with psycopg.connect(db.database_url) as conn:
        for trial in range(20):
            n = 400
            proba = rng.uniform(0.5, 1.0, n)
            strata = rng.integers(0, 3, n)
            covariates = np.log1p(rng.integers(0, 30, (n, 2)).astype(float))
            right = rng.random(n) < proba ** rng.uniform(0.5, 2.0)
            # with enough cells the isotonic knots are fitted too: both paths of the SQL function are covered
            cells = n if trial % 2 else 1200
            if cells > n:
                proba, strata = np.resize(proba, cells), np.resize(strata, cells)
                covariates, right = np.resize(covariates, (cells, 2)), np.resize(right, cells)
            calibrator = Calibrator().fit(np.column_stack([proba, 1 - proba]), np.where(right, 0, 1), strata,
                                          covariates=covariates)  # fmt: skip
            x = np.log(proba) - np.log1p(-proba)
            x[:3] = [0.0, 40.0, -3.0]  # a flat top, one beyond the cap, one below zero
            expected = calibrator.top(x, strata, covariates)
            knots = calibrator.knots_
            rows = conn.execute(
                "SELECT roar.calibrate_top(x, u, theta, %s, %s) FROM unnest(%s::float8[], %s::int[]) "
                "WITH ORDINALITY AS c (x, s, i) CROSS JOIN LATERAL (SELECT ARRAY[(%s::float8[])[i], (%s::float8[])[i]] "
                "AS u, (%s::float8[])[s * 4 + 1 : s * 4 + 4] AS theta) p ORDER BY i",
                (None if knots is None else knots[0].tolist(), None if knots is None else knots[1].tolist(),
                 x.tolist(), strata.tolist(), covariates[:, 0].tolist(), covariates[:, 1].tolist(),
                 [v for s in range(3) for v in calibrator.params_for(s)]),
            ).fetchall()  # fmt: skip
            np.testing.assert_allclose([r[0] for r in rows], expected, atol=1e-9, err_msg=f"trial {trial}")
