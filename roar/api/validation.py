"""What a 422 says, and validating large batches without holding the event loop.

A request may be wrong in a million places; the answer names the first
:data:`ERRORS_SHOWN` problems and counts all of them (issue 23: 500,000 bad
items made a 76 MB answer after 30 s, during which no other request was
served). Offending inputs are echoed cut short (:func:`json_safe`).

The items of ``POST /v1/observations`` (up to 100,000 rows) are validated
here, a chunk at a time, with the event loop free between chunks: pydantic
validates in Rust holding the GIL, so a thread would not help, and one
100,000-row call blocked every other request for seconds.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Sequence
from typing import Any

from fastapi.encoders import jsonable_encoder
from fastapi.responses import JSONResponse
from pydantic import TypeAdapter, ValidationError

from roar.api.schemas import Observation

ERRORS_SHOWN = 20  # problems listed in one 422; error_count says how many there were
ECHO_LIMIT = 200  # characters of an offending string an error message repeats
ECHO_ITEMS = 10  # items of an offending list (or keys of an object) an error message repeats
CHUNK = 1000  # observations validated between two turns of the event loop (about 30 ms on a loaded core)


ECHO_DEPTH = 20  # levels of nesting an error message repeats (a body 600 lists deep is not echoed whole)


def json_safe(value: Any, cut: bool = True, depth: int = ECHO_DEPTH) -> Any:
    """``value`` with what JSON cannot carry spelled out: NaN and infinities as text, lone surrogates escaped.

    Validation errors echo the offending input; without this, echoing a NaN
    or a lone surrogate back to the client would itself fail (a 500). A long
    string, list or object is cut: a 10 MB name or a list of 500,000 items is
    not worth sending back, nor is nesting beyond :data:`ECHO_DEPTH` levels
    (600 levels of lists made this recursion a 500).
    """
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if isinstance(value, str):
        text = value.encode("utf-8", "backslashreplace").decode("utf-8")
        return text if not cut or len(text) <= ECHO_LIMIT else f"{text[:ECHO_LIMIT]}... ({len(text)} characters)"
    limit = ECHO_ITEMS if cut else None
    if isinstance(value, dict | list | tuple) and depth <= 0:  # deeper than this: said, not echoed (no recursion)
        return f"... (nested deeper than {ECHO_DEPTH} levels)"
    if isinstance(value, dict):
        items = list(value.items())
        shown = {json_safe(k, cut, depth - 1): json_safe(v, cut, depth - 1) for k, v in items[:limit]}
        if len(items) > len(shown):
            shown["..."] = f"({len(items)} keys)"
        return shown
    if isinstance(value, list | tuple):
        kept = [json_safe(v, cut, depth - 1) for v in value[:limit]]
        return kept if len(value) == len(kept) else [*kept, f"... ({len(value)} items)"]
    return value


def rejection(errors: Sequence[dict[str, Any]], count: int | None = None) -> JSONResponse:
    """The 422 for validation errors: the first :data:`ERRORS_SHOWN` of them, and how many there were."""
    # cut first: an error about a list of 1,000,000 items holds that list as its input, and encoding it whole
    # took 17 s; then encode (a validator's exception in ctx), then make what the encoding produced safe
    shown = [json_safe(jsonable_encoder(json_safe(error)), cut=False) for error in errors[:ERRORS_SHOWN]]
    return JSONResponse({"detail": shown, "error_count": len(errors) if count is None else count}, status_code=422)


class Invalid(Exception):
    """Observations that failed validation: the first problems (located in the request) and their count."""

    def __init__(self, errors: list[dict[str, Any]], count: int) -> None:
        super().__init__(f"{count} validation errors")
        self.errors, self.count = errors, count


_OBSERVATIONS = TypeAdapter(list[Observation])


async def observations(rows: list[Any]) -> list[Any]:
    """The request's observation rows validated, :data:`CHUNK` at a time, yielding to the event loop between.

    Raises :class:`Invalid`. Every row is checked so the count is true, but
    only the first problems are built as messages (pydantic counts the rest
    without formatting them).
    """
    valid: list[Any] = []
    shown: list[dict[str, Any]] = []
    count = 0
    for start in range(0, len(rows), CHUNK):
        try:
            valid += _OBSERVATIONS.validate_python(rows[start : start + CHUNK], from_attributes=True)
        except ValidationError as exc:
            count += exc.error_count()
            if len(shown) < ERRORS_SHOWN:
                for error in exc.errors(include_url=False)[: ERRORS_SHOWN - len(shown)]:
                    index, *rest = error["loc"]
                    shown.append({**error, "loc": ("body", "observations", start + int(index), *rest)})
        await asyncio.sleep(0)
    if count:
        raise Invalid(shown, count)
    return valid
