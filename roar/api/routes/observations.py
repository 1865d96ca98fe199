"""POST /v1/observations: bulk insert of observations, validated, all or nothing."""

from __future__ import annotations

from collections import defaultdict

import psycopg
from fastapi import APIRouter, HTTPException, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from roar.api import validation
from roar.api.deps import LSN_HEADER, SettingsDep, WriteKey
from roar.api.schemas import ObservationBatch, Rejected, Written
from roar.db.importer import diagnose_records, merge_records
from roar.db.replication import commit_position

router = APIRouter(tags=["observations"])


@router.post(
    "/observations",
    response_model=Written,
    status_code=201,
    dependencies=[WriteKey],
    responses={
        401: {"description": "No API key"},
        409: {"description": "Concurrent writes to the same cells kept conflicting; nothing was written"},
        403: {"description": "Invalid API key"},
        413: {"description": "Too many rows or too large a body"},
        422: {"model": Rejected, "description": "Invalid rows; nothing was written"},
    },
)
async def post_observations(
    batch: ObservationBatch, request: Request, response: Response, settings: SettingsDep
) -> Written | JSONResponse:
    """Insert observations of any kind in one transaction: any bad row rejects the whole request.

    A null ``relation`` / ``effect`` asks ROAR to fill that cell. Observations
    never carry ``source = 'predicted'``: only the learner writes predictions.
    The validated rows go to the database's set-based merge in one round trip;
    should the database refuse the batch, the importer's checks then list every
    bad row (the fast path stops at the first). The ``X-ROAR-LSN`` header of
    the answer is the commit's WAL position: send it back with a read to be
    sure the read sees this write, even from a standby.
    """
    if len(batch.observations) > settings.api_max_rows:
        raise HTTPException(413, f"at most {settings.api_max_rows} observations per request, "
                                 f"got {len(batch.observations)}")  # fmt: skip
    try:
        rows = await validation.observations(batch.observations)
    except validation.Invalid as invalid:
        return validation.rejection(invalid.errors, invalid.count)
    groups: dict[str, list[tuple[int, dict]]] = defaultdict(list)
    for index, row in enumerate(rows):
        groups[row.kind].append((index, row.model_dump(exclude={"kind"})))
    pool = request.app.state.write_pool

    def write() -> tuple[dict[str, int], str]:
        with pool.connection() as conn:
            for attempt in range(1, CONFLICT_ATTEMPTS + 1):
                try:
                    with conn.transaction():
                        written = {}
                        for kind, items in groups.items():
                            result = merge_records(conn, [record for _, record in items], kind)
                            written[result.table] = result.rows
                    return written, commit_position(conn)  # committed: where that commit is in the WAL
                except REFUSALS as refused:
                    raise _diagnose(conn, groups, refused) from refused
                except psycopg.errors.TransactionRollback:
                    # another request wrote the same cells at the same moment (a deadlock PostgreSQL broke):
                    # nothing of this one was written, so it is simply tried again
                    if attempt == CONFLICT_ATTEMPTS:
                        raise
        raise AssertionError("unreachable")

    try:
        written, position = await run_in_threadpool(write)
        response.headers[LSN_HEADER] = position
        return Written(written=written)
    except _Rejected as rejected:
        return JSONResponse(rejected.body(), status_code=422)
    except psycopg.errors.TransactionRollback:
        return JSONResponse({"detail": "concurrent writes to the same cells kept conflicting; nothing was written, "
                                       "try again"}, status_code=409)  # fmt: skip


CONFLICT_ATTEMPTS = 3


class _Rejected(Exception):
    """The problems the database's rules found, each at its row of the request."""

    def __init__(self, errors: list[tuple[int, str]]) -> None:
        self.errors = sorted(errors)

    def body(self) -> dict:
        """The first :data:`~roar.api.validation.ERRORS_SHOWN` problems, and how many there were (a bounded 422)."""
        return {"detail": "observations rejected, nothing written", "errors": [
            {"row": row, "message": message} for row, message in self.errors[:validation.ERRORS_SHOWN]],
            "error_count": len(self.errors)}  # fmt: skip


# what the merge functions raise for a bad batch (a database outage is not among them: it becomes a 503)
REFUSALS = (psycopg.IntegrityError, psycopg.DataError, psycopg.errors.CardinalityViolation)


def _diagnose(conn: psycopg.Connection, groups: dict[str, list[tuple[int, dict]]], refused: psycopg.Error) -> _Rejected:
    """The fast path refused the batch: list every problem, each at its request row, with the rules it broke.

    The merge stops at the first problem; ``diagnose_records`` asks the same
    rule functions for all of them. Should they find nothing (a constraint
    only the table knows), the database's own message is the answer.
    """
    errors = []
    with conn.transaction(force_rollback=True):
        for kind, items in groups.items():
            errors += diagnose_records(conn, [record for _, record in items], kind, [index for index, _ in items])
    if not errors:
        errors = [(-1, f"database rejected the rows: {refused.diag.message_primary or refused}")]
    return _Rejected(errors)
