"""POST /v1/observations: bulk insert of observations, validated, all or nothing."""

from __future__ import annotations

import re
from collections import defaultdict
from pathlib import Path

import psycopg
from fastapi import APIRouter, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from roar.api.deps import SettingsDep, WriteKey
from roar.api.schemas import ObservationBatch, Rejected, Written
from roar.db.importer import ImportRejected, import_records, merge_records

router = APIRouter(tags=["observations"])


@router.post(
    "/observations",
    response_model=Written,
    status_code=201,
    dependencies=[WriteKey],
    responses={
        401: {"description": "No API key"},
        403: {"description": "Invalid API key"},
        413: {"description": "Too many rows or too large a body"},
        422: {"model": Rejected, "description": "Invalid rows; nothing was written"},
    },
)
async def post_observations(batch: ObservationBatch, request: Request, settings: SettingsDep) -> Written:
    """Insert observations of any kind in one transaction: any bad row rejects the whole request.

    A null ``relation`` / ``effect`` asks ROAR to fill that cell. Observations
    never carry ``source = 'predicted'``: only the learner writes predictions.
    The validated rows go to the database's set-based merge in one round trip;
    should the database refuse the batch, the importer's checks then list every
    bad row (the fast path stops at the first).
    """
    rows = batch.observations
    if len(rows) > settings.api_max_rows:
        raise HTTPException(413, f"at most {settings.api_max_rows} observations per request, got {len(rows)}")
    groups: dict[str, list[tuple[int, dict]]] = defaultdict(list)
    for index, row in enumerate(rows):
        groups[row.kind].append((index, row.model_dump(exclude={"kind"})))
    pool = request.app.state.write_pool

    def write() -> dict[str, int]:
        with pool.connection() as conn:
            try:
                with conn.transaction():
                    written = {}
                    for kind, items in groups.items():
                        result = merge_records(conn, [record for _, record in items], kind)
                        written[result.table] = result.rows
                    return written
            except REFUSALS as refused:
                raise _diagnose(conn, groups, refused) from refused

    try:
        return Written(written=await run_in_threadpool(write))
    except _Rejected as rejected:
        return JSONResponse(rejected.body(), status_code=422)


class _Rejected(Exception):
    """Import rejections, each with its record numbers mapped back to positions in the request."""

    def __init__(self, rejections: list[tuple[ImportRejected, list[int]]]) -> None:
        self.rejections = rejections

    def body(self) -> dict:
        errors = [
            {"row": _position(positions, line), "message": _renumbered(reason, positions)}
            for exc, positions in self.rejections
            for line, reason in exc.errors
        ]
        errors.sort(key=lambda e: e["row"])
        more = sum(exc.more for exc, _ in self.rejections)
        tail = f" (and {more} more problems)" if more else ""
        return {"detail": f"observations rejected, nothing written{tail}", "errors": errors}


def _position(positions: list[int], line: int) -> int:
    return positions[line - 1] if 0 < line <= len(positions) else -1


def _renumbered(reason: str, positions: list[int]) -> str:
    """The importer numbers records from 1 within their kind; the request's rows count from 0 overall."""
    return SAME_CELL.sub(lambda m: f"same cell as row {_position(positions, int(m.group(1)))}", reason)


SAME_CELL = re.compile(r"same cell as line (\d+)")

# what the merge functions raise for a bad batch (a database outage is not among them: it becomes a 503)
REFUSALS = (psycopg.IntegrityError, psycopg.DataError, psycopg.errors.CardinalityViolation)


def _diagnose(conn: psycopg.Connection, groups: dict[str, list[tuple[int, dict]]], refused: psycopg.Error) -> _Rejected:
    """The fast path refused the batch: find every problem, row by row, with the importer, and roll that back.

    The importer's checks cover every rule the merge enforces; should they find
    nothing, the database's own message is the answer.
    """
    rejections = []
    with conn.transaction(force_rollback=True):
        for kind, items in groups.items():
            try:
                import_records(conn, [record for _, record in items], kind, label=kind)
            except ImportRejected as exc:
                rejections.append((exc, [index for index, _ in items]))
    if not rejections:
        message = refused.diag.message_primary or str(refused)
        rejections = [(ImportRejected(Path("observations"), [(0, f"database rejected the rows: {message}")]), [])]
    return _Rejected(rejections)
