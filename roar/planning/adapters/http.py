"""The :class:`~roar.planning.ports.Replacements` port over ROAR's REST API (``POST /v1/replacements``)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import httpx

from roar.planning.ports import Cell, ReplacementError


class HttpReplacements:
    def __init__(self, base_url: str, timeout: float = 30.0) -> None:
        self.base_url = base_url.rstrip("/")
        self.timeout = timeout

    def ask(self, missing: str, required: Sequence[Cell], candidates: Sequence[str], min_confidence: float) -> Any:
        body = {
            "missing": missing,
            "required": [{"action": c.action, "role": c.role} for c in required],
            "candidates": list(candidates),
            "min_confidence": min_confidence,
        }
        try:
            answer = httpx.post(f"{self.base_url}/v1/replacements", json=body, timeout=self.timeout)
        except httpx.HTTPError as exc:
            raise ReplacementError(
                f"cannot reach the ROAR API at {self.base_url} ({exc}); start it with `roar api`"
            ) from exc
        if answer.status_code != 200:
            raise ReplacementError(f"ROAR answered {answer.status_code}: {answer.text}")
        return answer.json()


def served_database(url: str) -> str | None:
    """The database_id the API at ``url`` reports in /v1/health; None when nothing healthy answers there."""
    try:
        answer = httpx.get(f"{url.rstrip('/')}/v1/health", timeout=2.0)
        return str(answer.json().get("database_id", "unknown")) if answer.status_code < 500 else None
    except (httpx.HTTPError, ValueError, AttributeError):
        return None
