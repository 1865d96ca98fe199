"""POST /v1/observations: bulk insert of observations, validated, all or nothing."""

from __future__ import annotations

from collections import defaultdict

from fastapi import APIRouter, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from roar.api.deps import SettingsDep, WriteKey
from roar.api.schemas import ObservationBatch, Rejected, Written
from roar.db.importer import ImportRejected, import_records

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
    """
    rows = batch.observations
    if len(rows) > settings.api_max_rows:
        raise HTTPException(413, f"at most {settings.api_max_rows} observations per request, got {len(rows)}")
    groups: dict[str, list[tuple[int, dict]]] = defaultdict(list)
    for index, row in enumerate(rows):
        groups[row.kind].append((index, row.model_dump(exclude={"kind"})))
    pool = request.app.state.write_pool

    def write() -> dict[str, int]:
        written = {}
        with pool.connection() as conn, conn.transaction():
            for kind, items in groups.items():
                try:
                    result = import_records(conn, [record for _, record in items], kind, label=kind)
                except ImportRejected as exc:
                    raise _Rejected(exc, [index for index, _ in items]) from exc
                written[result.table] = result.rows
        return written

    try:
        return Written(written=await run_in_threadpool(write))
    except _Rejected as rejected:
        return JSONResponse(rejected.body(), status_code=422)


class _Rejected(Exception):
    """An import rejection with its record numbers mapped back to positions in the request."""

    def __init__(self, exc: ImportRejected, positions: list[int]) -> None:
        self.exc, self.positions = exc, positions

    def body(self) -> dict:
        errors = [
            {"row": self.positions[line - 1] if 0 < line <= len(self.positions) else -1, "message": reason}
            for line, reason in self.exc.errors
        ]
        more = f" (and {self.exc.more} more problems)" if self.exc.more else ""
        return {"detail": f"observations rejected, nothing written{more}", "errors": errors}
